"""The pure parts of the lab loop (no root, no processes): the network section of the config and its
merge with --link/--seed, the DDS environment per host, the byte categories, the open-loop time."""
import argparse

import pytest

from netlab import SpecError
from pbetc_core.validation import ParameterError
from pbetc_ros.demo import demo_network
from pbetc_ros.lab import LAB_HOSTS, category, dds_environment, network_from_config, open_loop

CONFIG = """\
/**:
  ros__parameters:
    plant:   {eps: 0.1, lambda: "0.25", q: 2.0, theta1: 1, theta2: 0, u0: "10*x**2*(x-1)**2", nodes: 201, dt: 0.001}
    trigger: {strategy: p-petc, c: 1.0}
    network:
      seed: 7
      links:
        "plant>controller": {loss: 5%, delay: 10ms~3ms}
        "controller>plant": "outage=20s+2s"
"""


def args(**kw):
    base = dict(hosts=False, link=[], seed=None, real_time_factor=None)
    return argparse.Namespace(**{**base, **kw})


def test_the_config_network_section_and_its_merge_with_the_command_line(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(CONFIG)
    net = network_from_config(cfg)
    assert net.seed == 7 and [s.name for s in net.links] == ["plant>controller", "controller>plant"]
    assert net.link("plant", "controller").loss == 0.05 and net.link("controller", "plant").outages[0].start == 20.0

    a = args(hosts=True, link=["plant>controller:delay=5ms", "monitor>plant:loss=1%"])
    merged = demo_network(a, str(cfg))
    assert a.real_time_factor == 1.0  # network runs default to real time
    assert merged.seed == 7
    assert merged.link("plant", "controller").loss == 0.0 and merged.link("plant", "controller").delay == 0.005
    assert merged.link("controller", "plant").outages and merged.link("monitor", "plant").loss == 0.01
    assert demo_network(args(hosts=True, seed=3), str(cfg)).seed == 3

    b = args()
    assert demo_network(b, str(cfg)) is None and b.real_time_factor == 2.0  # no --hosts: the section waits
    with pytest.raises(ParameterError, match="need --hosts"):
        demo_network(args(link=["plant>controller:loss=1%"]), str(cfg))
    with pytest.raises(SpecError, match="unknown host 'robot'"):
        demo_network(args(hosts=True, link=["robot>plant:loss=1%"]), str(cfg))
    bad = tmp_path / "bad.yaml"
    bad.write_text(CONFIG.replace("loss: 5%", "los: 5%"))
    with pytest.raises(SpecError, match=r"config .*bad.yaml: network: .*unknown key 'los'"):
        network_from_config(bad)


def test_dds_stays_on_the_lab_unicast_to_the_other_hosts():
    addresses = {h: f"198.18.0.{i + 1}" for i, h in enumerate(LAB_HOSTS)}
    env = dds_environment(addresses, "controller", {"ROS_LOCALHOST_ONLY": "1", "X": "y"})
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == "UDPv4" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_STATIC_PEERS"] == "198.18.0.1;198.18.0.3" and "ROS_LOCALHOST_ONLY" not in env and env["X"] == "y"


def test_byte_categories():
    assert category("data:rt/pbetc/profile") == "profile"
    assert category("data:rt/line_a/pbetc/profile") == "profile"  # a namespaced loop
    assert category("data:rt/pbetc/boundary_input") == "inputs" and category("data:rt/pbetc/applied_input") == "acks"
    assert category("data:rt/diagnostics") == "status" and category("data:rt/clock") == "clock"
    assert category("data:rt/pbetc/telemetry/lyapunov") == "telemetry"
    assert category("data:ros_discovery_info") == "ros_graph" and category("data:rt/rosout") == "ros_graph"
    assert category("data:?") == "other" and category("reliability:rt/pbetc/profile") == "reliability"
    assert category("discovery") == "discovery" and category("vendor") == "fastdds_statistics"
    assert category("ip_udp") == category("rtps_header") == "headers"
    assert category("non_udp") == category("incomplete") == category("other") == "other"


def rec(j, applied_t, outcome="applied", epoch=9):
    return {"epoch": epoch, "j": j, "t_j": 0.0, "U": 1.0, "received_wall": 0.0, "applied_t": applied_t,
            "outcome": outcome}


def test_open_loop_is_the_union_of_event_to_application_intervals():
    events = [0.0, 5.0, 5.5, 10.0, 11.0]
    # j = 1 never arrives (superseded), j = 2 arrives at 7.0 (an outage), j = 4 never: open until the end
    records = [rec(0, 0.005), rec(2, 7.0), rec(3, 10.001), rec(2, None, "stale")]
    got = open_loop(events, 9, records, end_t=12.0)
    assert got["open_loop_s"] == pytest.approx(0.005 + 2.0 + 0.001 + 1.0)
    assert got["open_loop_longest_s"] == pytest.approx(2.0) and got["open_loop_longest_from_t"] == 5.0
    assert got["inputs_never_applied"] == 1
    # an input of an older epoch does not close an event of the newer one
    assert open_loop([0.0], 9, [rec(0, 0.0, epoch=8)], end_t=3.0)["open_loop_s"] == pytest.approx(3.0)
