"""Flight software: the code that would run on the flight computer.

It knows the world only through MAVLink on its HIL port and its radio port and never
imports ``sitl`` or ``gcs``. The HIL client, estimation, control and modes arrive with the
flight-software issue; this package holds its entry point.
"""
