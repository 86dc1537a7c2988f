"""MAVLink dialect XML of the sailplane (``sailplane.xml``), shipped as package data."""
