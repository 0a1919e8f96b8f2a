"""ROS 2 recordings (rosbag2, sqlite3 or MCAP storage), read and written with the ``rosbags`` library.

No ROS installation is needed.  :func:`read_bag` turns the topics a TurtleBot3
publishes into arrays (:class:`Recording`); :func:`write_bag` writes messages of
the same types, so that a simulated run opens in Foxglove, RViz or
``ros2 bag play`` beside a real one (see :mod:`smc_tune.recordings.record`).

Times: a message's **bag time** is when the recorder received it; its
**stamp** is its header stamp.  Both are given in seconds from the bag's first
message.  Commands (``Twist`` has no header) are taken at their bag time.

Topics and types (the TurtleBot3 defaults; every name is an option):

================  ===============================================================
``/cmd_vel``      ``geometry_msgs/msg/Twist`` or ``TwistStamped``
``/odom``         ``nav_msgs/msg/Odometry``
``/scan``         ``sensor_msgs/msg/LaserScan``
ground truth      ``geometry_msgs/msg/PoseStamped``, ``nav_msgs/msg/Odometry``, or
                  ``tf2_msgs/msg/TFMessage`` (``/tf``) of a named child frame
================  ===============================================================
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..files import load_yaml

__all__ = ["Recording", "read_bag", "write_bag", "typestore", "bag_hash", "CMD_TYPES", "TRUTH_TYPES"]

CMD_TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
ODOM_TYPE = "nav_msgs/msg/Odometry"
SCAN_TYPE = "sensor_msgs/msg/LaserScan"
TRUTH_TYPES = ("geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage")
STORAGES = ("mcap", "sqlite3")


def typestore():
    """The ROS 2 Humble message definitions (the TurtleBot3's distribution)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@dataclass
class Recording:
    """The arrays of one recording (times in seconds from its first message)."""

    path: str
    storage: str
    sha256: str
    topics: dict  #: topic -> message type, every topic in the bag
    cmd: dict  #: t (bag time), u, w
    odom: dict  #: t, stamp, x, y, psi, u, w
    scan: dict | None = None  #: t, stamp, ranges (N, n_beams), angle_min, angle_increment, time_increment, ...
    truth: dict | None = None  #: t, stamp, x, y, psi
    names: dict = field(default_factory=dict)  #: which topic each part came from

    @property
    def duration(self) -> float:
        """The recording's length [s]: its last command or odometry message."""
        return float(max(self.cmd["t"][-1], self.odom["t"][-1]))


def bag_hash(path: Path) -> str:
    """SHA-256 over the bag's files (names and contents, in name order)."""
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        h.update(p.name.encode())
        with p.open("rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def _yaw(q) -> float:
    """The heading of a quaternion, unit or not (the form that does not assume ``|q| = 1``: a recorder that
    drops the normalisation still gives the right heading)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z)


def _stamp(h) -> float:
    return h.stamp.sec + 1e-9 * h.stamp.nanosec


def read_bag(path, *, cmd_topic: str = "/cmd_vel", odom_topic: str = "/odom", scan_topic: str | None = "/scan",
             truth_topic: str | None = None, truth_frame: str | None = None, need_scan: bool = False) -> Recording:
    """Read a rosbag2 recording (a bag folder, or its ``.mcap`` / ``.db3`` file).

    Raises :class:`~smc_tune.errors.InputError` with one message when the path
    is not a bag, a topic is missing or has another type, or the bag is
    truncated or corrupt.
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such bag (give the folder `ros2 bag record` wrote)")
    folder = path.parent if path.is_file() else path
    if not (folder / "metadata.yaml").exists():
        raise InputError(f"{path}: not a rosbag2 recording (no metadata.yaml in {folder})")
    load_yaml(folder / "metadata.yaml")  # (bounded: a hostile metadata.yaml cannot hang the reader below)
    try:
        reader = AnyReader([folder], default_typestore=typestore())
        reader.open()
    except Exception as exc:  # rosbags raises several error types for unreadable bags
        raise InputError(f"{path}: the bag is truncated or corrupt ({_short(exc)}); re-record it, "
                         f"or `ros2 bag reindex` it") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        storage = _storage(folder)

        def conns(topic, types, what, required=True):
            if topic is None:
                return []
            if topic not in topics:
                if not required:
                    return []
                have = ", ".join(f"{t} ({m.split('/')[-1]})" for t, m in sorted(topics.items())) or "none"
                raise InputError(f"{path}: no {what} topic {topic} in the bag (its topics: {have}); "
                                 f"name the right one with --{what}-topic")
            if topics[topic] not in types:
                raise InputError(f"{path}: {topic} is {topics[topic]}, expected {' or '.join(types)}")
            return [c for c in reader.connections if c.topic == topic]

        want = {"cmd": conns(cmd_topic, CMD_TYPES, "cmd"), "odom": conns(odom_topic, (ODOM_TYPE,), "odom"),
                "scan": conns(scan_topic, (SCAN_TYPE,), "scan", required=need_scan),
                "truth": conns(truth_topic, TRUTH_TYPES, "truth")}
        by_id = {id(c): k for k, cs in want.items() for c in cs}
        rows = {k: [] for k in want}
        try:
            for conn, t_ns, raw in reader.messages(connections=[c for cs in want.values() for c in cs]):
                msg = reader.deserialize(raw, conn.msgtype)
                rows[by_id[id(conn)]].append((t_ns, conn.msgtype, msg))
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{path}: the bag is truncated or corrupt ({_short(exc)}); "
                             f"re-record it, or `ros2 bag reindex` a sqlite3 bag") from None
        starts = [r[0][0] for r in rows.values() if r]
        if not starts:
            raise InputError(f"{path}: the bag holds no messages on {cmd_topic} or {odom_topic}")
        t_first = min(starts)
        for k, topic in (("cmd", cmd_topic), ("odom", odom_topic)):
            if len(rows[k]) < 2:
                raise InputError(f"{path}: {topic} has {len(rows[k])} message(s); a recording needs many")
        for k, topic in (("odom", odom_topic),):
            bad = [m.pose.pose.orientation for _, _, m in rows[k]]
            zero = sum(1 for q in bad if q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w < 1e-12)
            if zero:
                raise InputError(f"{path}: {topic} has {zero} pose(s) with a zero quaternion (no orientation)")
        rec = Recording(path=str(path), storage=storage, sha256=bag_hash(folder), topics=topics,
                        cmd=_cmd(rows["cmd"], t_first), odom=_odom(rows["odom"], t_first),
                        names={"cmd": cmd_topic, "odom": odom_topic})
        check_recording(rec, path)
        if rows["scan"]:
            rec.scan = _scan(rows["scan"], t_first)
            rec.names["scan"] = scan_topic
        if truth_topic is not None:
            rec.truth = _truth(rows["truth"], t_first, truth_frame, path, truth_topic)
            rec.names["truth"] = truth_topic
        return rec
    finally:
        reader.close()


#: What a recording of a ground robot may hold: speeds [m/s], turn rates [rad/s], the longest gap between two
#: messages of one topic [s], and how far a stamp may go back [s].
SANE = {"speed": 5.0, "turn": 50.0, "gap": 5.0, "back": 1e-3, "span": 4 * 3600.0}


def check_recording(rec: Recording, path) -> None:
    """Refuse, with one message naming the topic and what is wrong, a recording a fit cannot trust: non-finite
    values, commands or speeds no ground robot makes, times or stamps that go back, and gaps of more than
    :data:`SANE` ["gap"] seconds (a stamp jump of 1e6 s would also make the fits' arrays explode)."""
    for part, topic, keys in (("cmd", rec.names["cmd"], ("t", "u", "w")),
                              ("odom", rec.names["odom"], ("t", "stamp", "x", "y", "psi", "u", "w"))):
        d = getattr(rec, part)
        for k in keys:
            n_bad = int((~np.isfinite(d[k])).sum())
            if n_bad:
                raise InputError(f"{path}: {topic} has {n_bad} non-finite value(s) in {k}: a fit cannot use it "
                                 f"(cut the recording, or record it again)")
        for k, lim in (("u", SANE["speed"]), ("w", SANE["turn"])):
            over = int((np.abs(d[k]) > lim).sum())
            if over:
                raise InputError(f"{path}: {topic} has {over} value(s) of {k} beyond {lim:g} (largest "
                                 f"{np.abs(d[k]).max():.3g}): not a recording of a ground robot")
        for k in ("t", "stamp") if part == "odom" else ("t",):
            v = d[k]
            steps = np.diff(v)
            if len(steps) and steps.min() < -SANE["back"]:
                i = int(np.argmin(steps))
                raise InputError(f"{path}: {topic} {'stamps' if k == 'stamp' else 'times'} go back by "
                                 f"{-steps[i]:.3g} s at {v[i]:.3f} s: the recording is out of order")
            if len(steps) and steps.max() > SANE["gap"]:
                i = int(np.argmax(steps))
                raise InputError(f"{path}: {topic} {'stamps' if k == 'stamp' else 'times'} jump by "
                                 f"{steps[i]:.3g} s at {v[i]:.3f} s (more than {SANE['gap']:g} s between two "
                                 f"messages): cut the recording at the gap")
        if part == "cmd" and len(d["t"]) and float(d["t"][-1] - d["t"][0]) <= 0.0:
            raise InputError(f"{path}: every message of {topic} is at one time: the recording has no duration")
        if part == "odom" and len(d["stamp"]) > 1 and float(d["stamp"][-1] - d["stamp"][0]) <= 0.0:
            raise InputError(f"{path}: {topic} stamps do not advance (every one {d['stamp'][0]:.3f} s): the "
                             f"odometry's clock is not running")
    od = rec.odom
    for part, k in (("cmd", "t"), ("odom", "t"), ("odom", "stamp")):
        v = getattr(rec, part)[k]
        if len(v) and float(v.max() - v.min()) > SANE["span"]:
            raise InputError(f"{path}: {rec.names[part]} spans {float(v.max() - v.min()) / 3600:.1f} h (at most "
                             f"{SANE['span'] / 3600:g} h: the fits' time grids are sized from it); cut the recording")
    dt = np.diff(od["stamp"])
    step = np.hypot(np.diff(od["x"]), np.diff(od["y"]))
    ok = dt > 1e-3
    if ok.any():
        v = step[ok] / dt[ok]
        i = int(np.argmax(v))
        if v[i] > SANE["speed"]:
            k = int(np.flatnonzero(ok)[i])
            raise InputError(f"{path}: {rec.names['odom']} moves {step[k]:.3g} m in {dt[k]:.3g} s at "
                             f"{od['stamp'][k]:.3f} s ({v[i]:.3g} m/s, beyond {SANE['speed']:g}): positions in the "
                             f"wrong unit, or a pose reset")
    moving = (np.abs(od["u"]) > 0.02) | (np.abs(od["w"]) > 0.05)
    if len(rec.cmd["t"]) and moving.any() and od["t"][int(np.argmax(moving))] < rec.cmd["t"][0] - 0.2:
        t_move = float(od["t"][int(np.argmax(moving))])
        raise InputError(f"{path}: the robot moves at {t_move:.2f} s, before the first command on {rec.names['cmd']} "
                         f"({float(rec.cmd['t'][0]):.2f} s): the recording starts mid-run (start it with the robot "
                         f"standing still)")


def _short(exc) -> str:
    s = str(exc).strip().splitlines()
    return (s[0] if s else type(exc).__name__)[:200]


def _storage(folder: Path) -> str:
    try:
        _, meta = load_yaml(folder / "metadata.yaml")
        return str(meta["rosbag2_bagfile_information"]["storage_identifier"])
    except Exception:
        return "unknown"


def _cmd(rows, t0) -> dict:
    t, u, w = [], [], []
    for t_ns, typ, m in rows:
        tw = m.twist if typ.endswith("TwistStamped") else m
        t.append((t_ns - t0) * 1e-9)
        u.append(tw.linear.x)
        w.append(tw.angular.z)
    return {"t": np.array(t), "u": np.array(u), "w": np.array(w)}


def _odom(rows, t0) -> dict:
    out = {k: [] for k in ("t", "stamp", "x", "y", "psi", "u", "w")}
    for t_ns, _, m in rows:
        p = m.pose.pose
        out["t"].append((t_ns - t0) * 1e-9)
        out["stamp"].append(_stamp(m.header))
        out["x"].append(p.position.x)
        out["y"].append(p.position.y)
        out["psi"].append(_yaw(p.orientation))
        out["u"].append(m.twist.twist.linear.x)
        out["w"].append(m.twist.twist.angular.z)
    d = {k: np.array(v) for k, v in out.items()}
    d["stamp"] = d["stamp"] - t0 * 1e-9
    return d


def _scan(rows, t0) -> dict:
    n = {len(m.ranges) for _, _, m in rows}
    if len(n) != 1:
        raise InputError(f"scans of different lengths ({sorted(n)}) in one recording")
    m0 = rows[0][2]
    return {"t": np.array([(r[0] - t0) * 1e-9 for r in rows]),
            "stamp": np.array([_stamp(r[2].header) for r in rows]) - t0 * 1e-9,
            "ranges": np.array([np.asarray(r[2].ranges, dtype=float) for r in rows]),
            "angle_min": float(m0.angle_min), "angle_increment": float(m0.angle_increment),
            "time_increment": float(m0.time_increment), "scan_time": float(m0.scan_time),
            "range_min": float(m0.range_min), "range_max": float(m0.range_max)}


def _truth(rows, t0, frame, path, topic) -> dict:
    out = {k: [] for k in ("t", "stamp", "x", "y", "psi")}
    for t_ns, typ, m in rows:
        if typ.endswith("TFMessage"):
            if frame is None:
                raise InputError(f"{path}: the truth topic {topic} is /tf: name the robot's frame with --truth-frame")
            poses = [(tf.header, tf.transform.translation, tf.transform.rotation) for tf in m.transforms
                     if tf.child_frame_id == frame]
        elif typ.endswith("Odometry"):
            poses = [(m.header, m.pose.pose.position, m.pose.pose.orientation)]
        else:
            poses = [(m.header, m.pose.position, m.pose.orientation)]
        for h, p, q in poses:
            out["t"].append((t_ns - t0) * 1e-9)
            out["stamp"].append(_stamp(h) - t0 * 1e-9)
            out["x"].append(p.x)
            out["y"].append(p.y)
            out["psi"].append(_yaw(q))
    if len(out["t"]) < 2:
        where = f" of frame {frame}" if frame else ""
        raise InputError(f"{path}: {topic} has no poses{where}")
    return {k: np.array(v) for k, v in out.items()}


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------

#: rosbag2 metadata versions: 8 is what Humble's ``ros2 bag`` reads (and Jazzy's); 9 only Jazzy's and later.
BAG_VERSIONS = (8, 9)


def _latched_qos():
    """The QoS a recorder notes for a transient-local publisher (``/tf_static``, a latched reference)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)
    return [Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
                durability=QosDurability.TRANSIENT_LOCAL, deadline=never, lifespan=never,
                liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=never,
                avoid_ros_namespace_conventions=False)]


def write_bag(path, streams, *, storage: str = "mcap", version: int = 8, t0: float = 0.0) -> Path:
    """Write ``streams`` as a rosbag2 folder: ``[(topic, msgtype, [(t_seconds, message), ...]), ...]``, a stream
    with a fourth element ``True`` recorded as transient local (latched: a late subscriber, RViz, gets it).

    ``version`` 8 (the default) is read by Humble's ``ros2 bag`` and later ones; ``t0`` [s] is added to every
    bag time (the messages' own stamps are the builders', :class:`Messages`).  The folder is written under a
    temporary name and renamed when complete, so that ``path`` is either a whole bag or absent, and the storage
    file inside is named after the bag (``<name>.mcap``).  An existing ``path`` is an input error (a bag is never
    overwritten).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        raise InputError(f"storage must be one of {', '.join(STORAGES)}, got {storage!r}")
    if version not in BAG_VERSIONS:
        raise InputError(f"the bag version must be 8 (Humble and later) or 9 (Jazzy and later), got {version!r}")
    path = Path(path)
    if path.exists():
        raise InputError(f"{path} exists already: a bag is never overwritten (remove it or choose another --out)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create {path.parent}: {exc.strerror}") from None
    tmp_dir = path.parent / f".{path.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp_dir, ignore_errors=True)
    tmp = tmp_dir / path.name  # (the storage file is named after the folder the writer makes)
    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    try:
        tmp_dir.mkdir()
        with Writer(tmp, version=version, storage_plugin=plugin) as writer:
            conns = []
            for stream in streams:
                topic, typ, msgs = stream[:3]
                qos = _latched_qos() if len(stream) > 3 and stream[3] else ()
                conns.append((writer.add_connection(topic, typ, typestore=ts, offered_qos_profiles=qos), typ, msgs))
            # Messages in time order over all topics, as a recorder writes them.
            events = sorted(((int(round((t + t0) * 1e9)), i, j) for i, (_, _, msgs) in enumerate(conns)
                             for j, (t, _) in enumerate(msgs)))
            for t_ns, i, j in events:
                conn, typ, msgs = conns[i]
                writer.write(conn, t_ns, ts.serialize_cdr(msgs[j][1], typ))
        os.replace(tmp, path)
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return path


class Messages:
    """Builders of the messages :mod:`smc_tune.recordings.record` writes (ROS 2 Humble definitions)."""

    def __init__(self, t0: float = 0.0):
        self.ts = typestore()
        T = self.ts.types
        self.T = T
        self.t0 = float(t0)  #: added to every stamp [s] (a bag's start on the wall clock, or 0)

    def time(self, t: float):
        t = t + self.t0
        sec = int(math.floor(t))
        return self.T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)

    def header(self, t: float, frame: str):
        return self.T["std_msgs/msg/Header"](stamp=self.time(t), frame_id=frame)

    def quat(self, psi: float):
        return self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(psi / 2), w=math.cos(psi / 2))

    def vec(self, x=0.0, y=0.0, z=0.0):
        return self.T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def pose(self, x, y, psi):
        return self.T["geometry_msgs/msg/Pose"](position=self.T["geometry_msgs/msg/Point"](x=float(x), y=float(y),
                                                                                            z=0.0),
                                                orientation=self.quat(float(psi)))

    def twist(self, u, w):
        return self.T["geometry_msgs/msg/Twist"](linear=self.vec(u), angular=self.vec(0.0, 0.0, w))

    def odometry(self, t, x, y, psi, u, w, frame="odom", child="base_footprint"):
        T = self.T
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t, frame), child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(x, y, psi), covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=self.twist(u, w), covariance=np.zeros(36)))

    def tf(self, t, x, y, psi, frame="odom", child="base_footprint"):
        T = self.T
        tr = T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, frame), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=self.vec(x, y), rotation=self.quat(float(psi))))
        return T["tf2_msgs/msg/TFMessage"](transforms=[tr])

    def scan(self, t, ranges, *, angle_increment, time_increment, scan_time, range_min, range_max,
             frame="base_scan"):
        n = len(ranges)
        return self.T["sensor_msgs/msg/LaserScan"](
            header=self.header(t, frame), angle_min=0.0, angle_max=float(angle_increment * (n - 1)),
            angle_increment=float(angle_increment), time_increment=float(time_increment),
            scan_time=float(scan_time), range_min=float(range_min), range_max=float(range_max),
            ranges=np.asarray(ranges, dtype=np.float32), intensities=np.zeros(n, dtype=np.float32))

    def path(self, t, xs, ys, frame="odom"):
        T = self.T
        poses = []
        for i in range(len(xs)):
            j = min(i + 1, len(xs) - 1)
            k = max(j - 1, 0)
            psi = math.atan2(ys[j] - ys[k], xs[j] - xs[k]) if j != k else 0.0
            poses.append(T["geometry_msgs/msg/PoseStamped"](header=self.header(t, frame),
                                                              pose=self.pose(xs[i], ys[i], psi)))
        return T["nav_msgs/msg/Path"](header=self.header(t, frame), poses=poses)

    def markers(self, t, obstacles, frame="odom"):
        """Boxes as cubes and cylinders as cylinders, 0.2 m tall, in one ``MarkerArray``."""
        T = self.T
        M = T["visualization_msgs/msg/Marker"]
        out = []
        for i, ob in enumerate(obstacles):
            if ob.kind == "box":
                kind, scale, yaw = M.CUBE, self.vec(ob.size[0], ob.size[1], 0.2), ob.yaw
            else:
                kind, scale, yaw = M.CYLINDER, self.vec(2 * ob.radius, 2 * ob.radius, 0.2), 0.0
            pose = self.pose(ob.center[0], ob.center[1], yaw)
            pose.position.z = 0.1
            out.append(M(header=self.header(t, frame), ns="obstacles", id=i, type=kind, action=M.ADD, pose=pose,
                         scale=scale, color=T["std_msgs/msg/ColorRGBA"](r=0.8, g=0.5, b=0.2, a=1.0),
                         lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
                         points=[], colors=[], texture_resource="",
                         texture=T["sensor_msgs/msg/CompressedImage"](header=self.header(t, frame), format="",
                                                                     data=np.zeros(0, dtype=np.uint8)),
                         uv_coordinates=[], text="", mesh_resource="",
                         mesh_file=T["visualization_msgs/msg/MeshFile"](filename="",
                                                                       data=np.zeros(0, dtype=np.uint8)),
                         mesh_use_embedded_materials=False))
        return T["visualization_msgs/msg/MarkerArray"](markers=out)
