"""ehss_live's package tests (pure, no ROS graph; run by `colcon test` and by `tools/ehss test`): the
per-channel decimator passes at most one sample per period and never bursts after a stall; rates are
parsed with a reason when refused."""

import pytest

from ehss_live.channels import Decimator, parse_rates


def test_decimator_rate_and_no_catch_up_burst() -> None:
    d = Decimator(50.0)  # 20 ms
    polls = range(0, 1_000_000_000, 1_000_000)  # 1 kHz polls for 1 s
    assert sum(d.due(t) for t in polls) == 50
    d = Decimator(50.0)
    assert d.due(0) and not d.due(10_000_000) and d.due(20_000_000)
    assert d.due(500_000_000)  # after a 480 ms stall: one sample ...
    assert not d.due(501_000_000) and d.wait_ns(501_000_000) == 19_000_000  # ... and no burst


def test_rates_resolve_in_the_namespace_and_refuse_bad_values() -> None:
    assert parse_rates(['plant_state=200', '/clock=10'], '/rig2') == {'/rig2/plant_state': 200.0,
                                                                     '/clock': 10.0}
    for bad, why in (('plant_state=0', 'must be in'), ('plant_state=fast', 'not a number'),
                     ('plant_state', 'TOPIC=HZ')):
        with pytest.raises(ValueError, match=why):
            parse_rates([bad], '/ehss')
