"""The impairment spec: both forms parse to the same thing, and every malformed form names its problem."""
import pytest

from netlab.errors import SpecError
from netlab.spec import Burst, LinkSpec, NetworkSpec, Outage, parse_link

HOSTS = ["plant", "controller", "monitor"]


def test_cli_form_parses_to_si_units():
    net = NetworkSpec.parse(["plant>controller:loss=5%,delay=10ms~3ms",
                             "controller>plant:outage=20s+2s,outage=wall:500ms+250ms",
                             "monitor>plant:burst=2%/50ms,burst_loss=80%,delay=4ms~1ms,dist=uniform,reorder=no"],
                            seed=7, hosts=HOSTS)
    assert net.seed == 7
    pc = net.link("plant", "controller")
    assert (pc.loss, pc.delay, pc.jitter, pc.dist, pc.reorder) == (0.05, 0.01, 0.003, "normal", True)
    cp = net.link("controller", "plant")
    assert cp.outages == (Outage(20.0, 2.0, "sim"), Outage(0.5, 0.25, "wall"))
    mp = net.link("monitor", "plant")
    assert mp.burst == Burst(0.02, 0.05) and mp.burst_loss == 0.8
    assert (mp.dist, mp.reorder) == ("uniform", False)
    assert net.link("plant", "monitor").ideal and not pc.ideal


def test_dict_form_equals_cli_form_and_round_trips():
    cli = NetworkSpec.parse(["plant>controller:loss=5%,delay=10ms~3ms", "controller>plant:outage=20s+2s"], seed=7)
    yaml_like = {"seed": 7, "links": {"plant>controller": {"loss": "5%", "delay": "10ms~3ms"},
                                      "controller>plant": {"outage": ["20s+2s"]}}}
    assert NetworkSpec.from_dict(yaml_like, hosts=HOSTS) == cli
    assert NetworkSpec.from_dict({"seed": 7, "links": {"plant>controller": "loss=5%,delay=10ms~3ms",
                                                       "controller>plant": "outage=20s+2s"}}) == cli
    assert NetworkSpec.from_dict(cli.to_dict()) == cli
    assert NetworkSpec.parse([s.format() for s in cli.links], seed=7) == cli
    assert NetworkSpec.from_dict({"links": {"a>b": {"reorder": False}}}).link("a", "b").reorder is False
    assert NetworkSpec.from_dict(None) == NetworkSpec()


def test_outage_windows_in_sim_and_wall_time():
    sim, wall = Outage(20.0, 2.0, "sim"), Outage(20.0, 2.0, "wall")
    assert sim.wall_window(100.0, rtf=2.0) == (110.0, 111.0)
    assert wall.wall_window(100.0, rtf=2.0) == (120.0, 122.0)


@pytest.mark.parametrize("links, message", [
    (["plant>controler:loss=5%"], "unknown host 'controler'"),
    (["plant>controller:lost=5%"], "unknown key 'lost'"),
    (["plant>controller:loss=150%"], "within 0%..100%"),
    (["plant>controller:loss=-1%"], "within 0%..100%"),
    (["plant>controller:loss=5"], "write it as a percentage"),
    (["plant>controller:delay=-3ms"], "must not be negative"),
    (["plant>controller:delay=3mm"], "unknown unit 'mm'"),
    (["plant>controller:delay=3"], "missing unit"),
    (["plant>controller:delay=10ms~2"], "missing unit"),
    (["plant>controller:delay=1ms~2ms,dist=uniform"], "exceeds the delay"),
    (["plant>controller:dist=pareto"], "expected normal or uniform"),
    (["plant>controller:reorder=maybe"], "expected yes or no"),
    (["plant>controller:outage=20s"], "expected START+DURATION"),
    (["plant>controller:outage=20s+0s"], "duration must be positive"),
    (["plant>controller:burst=5%"], "expected SHARE/MEAN_BURST"),
    (["plant>controller:burst=5%/0ms"], "mean burst must be positive"),
    (["plant>controller:loss=5%,loss=6%"], "given twice"),
    (["plant>controller:loss"], "expected key=value"),
    (["plant>controller:loss=5%", "plant>controller:delay=5ms"], "duplicate link plant>controller"),
    (["plant-controller:loss=5%"], "expected 'src>dst'"),
    (["plant>controller"], "expected 'src>dst:key=value"),
    (["plant>plant:loss=5%"], "to itself"),
    (["Plant>controller:loss=5%"], "bad host name 'Plant'"),
])
def test_malformed_cli_specs_name_the_problem(links, message):
    with pytest.raises(SpecError, match=message.replace("+", r"\+").replace("(", r"\(")):
        NetworkSpec.parse(links, seed=1, hosts=HOSTS)


@pytest.mark.parametrize("data, message", [
    ({"seed": 7, "link": {}}, "unknown key 'link'"),
    ({"seed": -1}, "non-negative integer"),
    ({"seed": "7"}, "non-negative integer"),
    ({"links": {"plant>controller": {"loss": 0.05}}}, "write the value as text"),
    ({"links": {"plant>controller": {"jitter": "3ms"}}}, "unknown key 'jitter'"),
    ({"links": {"plant>controller": 5}}, "expected a mapping of keys"),
    ({"links": "plant>controller:loss=5%"}, "expected a mapping"),
    ({"links": {"plant>nobody": {"loss": "5%"}}}, "unknown host 'nobody'"),
    ([1, 2], "expected a mapping"),
])
def test_malformed_dict_specs_name_the_problem(data, message):
    with pytest.raises(SpecError, match=message):
        NetworkSpec.from_dict(data, hosts=HOSTS)


def test_spec_error_is_a_value_error_with_one_line():
    with pytest.raises(ValueError) as err:
        parse_link("a>b:loss=200%")
    assert "\n" not in str(err.value)


def test_ideal_link_formats_empty():
    assert LinkSpec("a", "b").format() == "a>b:" and parse_link("a>b:") == LinkSpec("a", "b")


def test_command_line_options():
    import argparse

    from netlab.spec import add_arguments, from_arguments

    ap = argparse.ArgumentParser()
    add_arguments(ap)
    args = ap.parse_args(["--link", "plant>controller:loss=5%", "--link", "controller>plant:delay=5ms", "--seed", "7"])
    net = from_arguments(args, hosts=HOSTS)
    assert net == NetworkSpec.parse(["plant>controller:loss=5%", "controller>plant:delay=5ms"], seed=7)
    assert from_arguments(ap.parse_args([])) == NetworkSpec()
    assert net.format_args() == ["--seed", "7", "--link", "plant>controller:loss=5%",
                                 "--link", "controller>plant:delay=5ms"]
