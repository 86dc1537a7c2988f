"""A parameter value inside its declared range boots the flight software.

Found by booting at every parameter's minimum and maximum (318 control designs, minutes:
not run here): AF_CD0 = 0.2 made the lateral LQR fail (LinAlgError) and the flight
software die at boot. The range now ends where the design still has a solution.
"""

import pytest

from flight_sw.app import FlightSoftware
from flight_sw.app import all_params
from flight_sw.params import ParamStore

TABLE = {p.name: p for p in all_params()}


@pytest.mark.parametrize("name", ["AF_CD0"])
def test_the_flight_software_boots_at_the_top_of_a_range(name):
    value = TABLE[name].max
    fsw = FlightSoftware(ParamStore(all_params(), {name: value}))
    assert fsw.params[name] == value


def test_a_value_a_component_cannot_use_is_refused_and_the_old_one_kept():
    """A PARAM_SET inside the range whose redesign fails is refused (the radio then echoes
    the old value), instead of escaping from the flight software's message handler."""
    from flight_sw.params import Param, ParamError

    store = ParamStore([Param("AF_X", 1.0, "", 0.0, 10.0, "test")])
    seen = []

    def redesign(name, value):
        seen.append(value)
        if value > 5.0:
            raise ValueError("no stabilising solution")  # as numpy's LinAlgError is

    store.on_change(redesign)
    assert store.set("AF_X", 2.0) == 2.0
    with pytest.raises(ParamError, match="AF_X: 7 refused: ValueError: no stabilising solution"):
        store.set("AF_X", 7.0)
    assert store["AF_X"] == 2.0 and seen == [2.0, 7.0, 2.0]
