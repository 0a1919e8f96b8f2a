"""A corpus of damaged recordings: each is refused with one message naming the topic and what is wrong, or it
calibrates to the clean recording's profile within the stated tolerance, or the field is "not determined" (never
a number fitted to damage).

The clean recording: 30 s of the figure-eight on a burger plant with known latency, lag and wheels, recorded by the
toolkit (``run_streams``); each case damages its messages before the bag is written.
"""

import dataclasses
import math

import numpy as np
import pytest

from smc_tune.errors import InputError
from smc_tune.model.plant import load_profile
from smc_tune.model.scenario import load_scenario
from smc_tune.recordings.bag import read_bag, write_bag
from smc_tune.recordings.calibrate import calibrate
from smc_tune.recordings.record import run_streams, simulate_run
from smc_tune.sim import SimConfig

BASE = load_profile("burger")
PLANT = BASE.replace(cmd_latency=0.06, lag_tau=0.04, wheel_scale_left=1.01, wheel_scale_right=0.99)
GAINS = [1.0, 0.5, 1e-6, 0.02]
#: How far a tolerated damage may move a fitted number from the clean recording's.
TOLERANCE = {"cmd_latency": 0.01, "lag_tau": 0.01, "wheel_scale_left": 0.005, "wheel_scale_right": 0.005,
             "track_scale": 0.01, "odom_rate": 0.5, "odom_latency": 0.01, "scan_rate": 0.2, "scan_latency": 0.01,
             "noise_sigma": 0.003}


def _set(msg, path: str, value):
    """A copy of a (nested dataclass) message with the field at the dotted ``path`` replaced."""
    head, _, rest = path.partition(".")
    return dataclasses.replace(msg, **{head: _set(getattr(msg, head), rest, value) if rest else value})


def _get(msg, path: str):
    for p in path.split("."):
        msg = getattr(msg, p)
    return msg


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    sc = load_scenario("figure_eight").model_copy(update={"duration": 30.0, "settle_time": 5.0})
    cfg = SimConfig(plant=PLANT)
    run = simulate_run(GAINS, sc, cfg, seed=1)
    streams = [list(s) for s in run_streams(run, sc, cfg, seed=1)]
    bag = write_bag(tmp_path_factory.mktemp("clean") / "bag", [tuple(s) for s in streams])
    cal = calibrate(read_bag(bag, truth_topic="/ground_truth"), BASE, n_boot=20)
    return streams, cal


def _field(topic, path, k, value):
    def f(by):
        rows = by[topic][2]
        for i in (k if isinstance(k, (list, range)) else [k]):
            t, m = rows[i]
            rows[i] = (t, _set(m, path, value(_get(m, path)) if callable(value) else value))
    return f


def _stamps(topic, fn, move_receipt: bool = False):
    """Every message's header stamp through ``fn(index, seconds)`` (with ``move_receipt``, its receive time by
    the same shift: the message itself arrives then)."""
    def f(by):
        rows = by[topic][2]
        for i, (t, m) in enumerate(rows):
            st = m.header.stamp
            s = st.sec + 1e-9 * st.nanosec
            s2 = fn(i, s)
            sec = int(math.floor(s2))
            stamp = dataclasses.replace(st, sec=sec, nanosec=int((s2 - sec) * 1e9))
            rows[i] = (t + (s2 - s) if move_receipt else t, _set(m, "header.stamp", stamp))
    return f


def _times(topic, fn):
    def f(by):
        rows = by[topic][2]
        by[topic][2] = [(fn(i, t), m) for i, (t, m) in enumerate(rows)]
    return f


def _drop(topic, keep):
    def f(by):
        by[topic][2] = [r for i, r in enumerate(by[topic][2]) if keep(i)]
    return f


def _scale_positions(factor):
    def f(by):
        rows = by["/odom"][2]
        for i, (t, m) in enumerate(rows):
            p = m.pose.pose.position
            rows[i] = (t, _set(m, "pose.pose.position", dataclasses.replace(p, x=p.x * factor, y=p.y * factor)))
    return f


U, W = "linear.x", "angular.z"
OX, OY, OQ = "pose.pose.position.x", "pose.pose.position.y", "pose.pose.orientation"
OU, OW = "twist.twist.linear.x", "twist.twist.angular.z"
MID = range(100, 110)

#: (label, damage, the refusal's words)
REFUSED = [
    ("NaN commands at the start", _field("/cmd_vel", U, range(0, 10), math.nan), "non-finite value(s) in u"),
    ("NaN commands in the middle", _field("/cmd_vel", U, MID, math.nan), "non-finite value(s) in u"),
    ("one NaN command at the end", _field("/cmd_vel", U, -1, math.nan), "non-finite value(s) in u"),
    ("NaN turn commands", _field("/cmd_vel", W, MID, math.nan), "non-finite value(s) in w"),
    ("inf commands", _field("/cmd_vel", U, MID, math.inf), "non-finite value(s) in u"),
    ("-inf turn commands", _field("/cmd_vel", W, MID, -math.inf), "non-finite value(s) in w"),
    ("NaN odometry x", _field("/odom", OX, MID, math.nan), "non-finite value(s) in x"),
    ("NaN odometry y", _field("/odom", OY, range(3, 5), math.nan), "non-finite value(s) in y"),
    ("inf odometry speed", _field("/odom", OU, MID, math.inf), "non-finite value(s) in u"),
    ("NaN odometry turn rate", _field("/odom", OW, MID, math.nan), "non-finite value(s) in w"),
    ("NaN quaternion", _field("/odom", OQ + ".w", MID, math.nan), "psi"),
    ("zero quaternion", _field("/odom", OQ, 5, lambda q: dataclasses.replace(q, x=0.0, y=0.0, z=0.0, w=0.0)),
     "zero quaternion"),
    ("commands of 1e300", _field("/cmd_vel", U, MID, 1e300), "beyond 5"),
    ("turn commands of 1000 rad/s", _field("/cmd_vel", W, MID, 1000.0), "beyond 50"),
    ("odometry speed of 50 m/s", _field("/odom", OU, MID, 50.0), "beyond 5"),
    ("odometry speeds in cm/s", _field("/odom", OU, range(0, 600), lambda v: 100 * v + 6.0), "beyond 5"),
    ("turn commands in deg/s, one of them fast", _field("/cmd_vel", W, range(0, 300),
                                                        lambda v: math.degrees(v) + 60.0), "beyond 50"),
    ("odometry stamps reversed", _stamps("/odom", lambda i, s: 1e9 - s), "stamps go back"),
    ("odometry stamps 50 ms back once", _stamps("/odom", lambda i, s: s - 0.1 if i == 300 else s),
     "stamps go back"),
    ("odometry stamps all zero", _stamps("/odom", lambda i, s: 0.0), "stamps do not advance"),
    ("odometry stamps in milliseconds", _stamps("/odom", lambda i, s: 1000.0 * s), "jump by"),
    ("odometry stamps jump by 1000 s", _stamps("/odom", lambda i, s: s + (1000.0 if i > 300 else 0.0), True),
     "jump by"),
    ("odometry stamps jump by 1e6 s", _stamps("/odom", lambda i, s: s + (1e6 if i > 300 else 0.0)),
     "jump by"),
    ("odometry receive times go back", _times("/odom", lambda i, t: t - 1.0 if i == 200 else t), "go back"),
    ("a command stream that stalls 8 s", _drop("/cmd_vel", lambda i: not 50 <= i < 130), "jump by"),
    ("odometry that stalls 8 s", _drop("/odom", lambda i: not 100 <= i < 260), "jump by"),
    ("every command at one time", _times("/cmd_vel", lambda i, t: 0.0), "at one time"),
    ("odometry positions in mm", _scale_positions(1000.0), "moves"),
    ("odometry that teleports 10 m", _field("/odom", OX, 300, lambda v: v + 10.0), "moves"),
    ("odometry receive times jump by 1e6 s", _times("/odom", lambda i, t: t + (1e6 if i > 300 else 0.0)),
     "jump by"),
    ("the first commands lost (a recording started mid-run)", _drop("/cmd_vel", lambda i: i >= 5),
     "before the first command"),
    ("odometry stamps that wander by seconds", _stamps("/odom", lambda i, s: s + 3.0 * (i % 2)),
     "stamps go back"),
]

#: (label, damage): a recording a fit may still use; its numbers within TOLERANCE of the clean one's
TOLERATED = [
    ("quaternions scaled by 2", _field("/odom", OQ, range(0, 600),
                                       lambda q: dataclasses.replace(q, x=2 * q.x, y=2 * q.y, z=2 * q.z, w=2 * q.w))),
    ("5 odometry messages lost", _drop("/odom", lambda i: i not in (37, 111, 222, 333, 444))),
    ("one odometry message twice", lambda by: by["/odom"][2].insert(200, by["/odom"][2][200])),
    ("every command twice", lambda by: by.__setitem__("/cmd_vel", [by["/cmd_vel"][0], by["/cmd_vel"][1],
                                                                   [r for r in by["/cmd_vel"][2] for _ in (0, 1)]])),
    ("NaN covariance in odometry", _field("/odom", "pose.covariance", range(0, 600),
                                          lambda c: c * math.nan)),
    ("NaN where a scan has no return (as the LDS-02)", _field("/scan", "ranges", range(0, 100),
                                                              lambda r: np.where(r > 0, r, np.nan))),
    ("scan range_min 0.0 (as the LDS-02)", _field("/scan", "range_min", range(0, 100), 0.0)),
    ("the last second of odometry lost", lambda by: by["/odom"][2].__delitem__(slice(-20, None))),
]


def _write(tmp_path, streams, damage):
    by = {s[0]: [list(x) if isinstance(x, list) else x for x in s] for s in streams}
    by = {k: [v[0], v[1], list(v[2]), *v[3:]] for k, v in by.items()}
    damage(by)
    return write_bag(tmp_path / "bag", [tuple(v) for v in by.values()])


@pytest.mark.parametrize("label,damage,needle", REFUSED, ids=[r[0] for r in REFUSED])
def test_a_damaged_recording_is_refused_with_one_message(tmp_path, clean, label, damage, needle):
    bag = _write(tmp_path, clean[0], damage)
    with pytest.raises(InputError) as exc:
        read_bag(bag, truth_topic="/ground_truth")
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg, msg


@pytest.mark.parametrize("label,damage", TOLERATED, ids=[t[0] for t in TOLERATED])
def test_a_tolerable_damage_calibrates_to_the_clean_profile_or_says_not_determined(tmp_path, clean, label, damage):
    bag = _write(tmp_path, clean[0], damage)
    cal = calibrate(read_bag(bag, truth_topic="/ground_truth"), BASE, n_boot=20)
    ref = clean[1]
    for k, tol in TOLERANCE.items():
        e, r = cal.estimates.get(k), ref.estimates.get(k)
        if e is None or r is None or not r.determined:
            continue
        if e.determined:
            assert abs(e.value - r.value) <= tol, (k, e.value, r.value)
        else:
            assert e.note, k  # (not determined, with its reason: never a number)


def test_the_corpus_holds_at_least_40_damaged_recordings():
    assert len(REFUSED) + len(TOLERATED) >= 40
