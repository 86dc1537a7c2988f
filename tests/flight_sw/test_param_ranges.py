"""A parameter value inside its declared range boots the flight software.

Found by booting at every parameter's minimum and maximum (318 control designs, minutes:
not run here): AF_CD0 = 0.2 made the lateral LQR fail (LinAlgError) and the flight
software die at boot. The range now ends where the design still has a solution.
"""

import pytest

from flight_sw.app import FlightSoftware
from flight_sw.params import ParamStore, all_params

TABLE = {p.name: p for p in all_params()}


@pytest.mark.parametrize("name", ["AF_CD0"])
def test_the_flight_software_boots_at_the_top_of_a_range(name):
    value = TABLE[name].max
    fsw = FlightSoftware(ParamStore(all_params(), {name: value}))
    assert fsw.params[name] == value
