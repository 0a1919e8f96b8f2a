"""A stand-in for the parts of rclpy and the ROS 2 message packages the node uses (no ROS installation here).

It has rclpy's names and call signatures (Node.declare_parameter with a ParameterDescriptor, read-only
parameters refused by set_parameters, parameter callbacks, publishers that record, a clock the test moves,
spin_once, init/ok/shutdown, SignalHandlerOptions, ExternalShutdownException, a LifecycleNode whose transitions
run synchronously) and messages with the fields the
node reads and writes.  ``install(overrides)`` puts the modules in ``sys.modules``.
"""

from __future__ import annotations

import sys
import types
from dataclasses import dataclass, field


class _Msg:
    def __init__(self, **kw):
        for k, v in kw.items():
            setattr(self, k, v)


class Vector3(_Msg):
    def __init__(self, **kw):
        self.x = self.y = self.z = 0.0
        super().__init__(**kw)


class Quaternion(_Msg):
    def __init__(self, **kw):
        self.x = self.y = self.z = 0.0
        self.w = 1.0
        super().__init__(**kw)


class Twist(_Msg):
    def __init__(self):
        self.linear, self.angular = Vector3(), Vector3()


class Time(_Msg):
    def __init__(self, sec=0, nanosec=0):
        self.sec, self.nanosec = sec, nanosec


class Header(_Msg):
    def __init__(self):
        self.stamp, self.frame_id = Time(), ""


class TwistStamped(_Msg):
    def __init__(self):
        self.header, self.twist = Header(), Twist()


class Pose(_Msg):
    def __init__(self):
        self.position, self.orientation = Vector3(), Quaternion()


class PoseStamped(_Msg):
    def __init__(self):
        self.header, self.pose = Header(), Pose()


class Odometry(_Msg):
    def __init__(self):
        self.header = Header()
        self.pose = types.SimpleNamespace(pose=Pose())


class Path(_Msg):
    def __init__(self):
        self.header, self.poses = Header(), []


class LaserScan(_Msg):
    def __init__(self, **kw):
        self.header = Header()
        self.angle_min, self.angle_increment, self.range_min, self.range_max, self.ranges = 0.0, 0.0, 0.0, 0.0, []
        super().__init__(**kw)


class String(_Msg):
    def __init__(self, data=""):
        self.data = data


class ParameterDescriptor(_Msg):
    def __init__(self, description="", read_only=False, **kw):
        self.description, self.read_only, self.floating_point_range = description, read_only, []
        super().__init__(**kw)


class FloatingPointRange(_Msg):
    def __init__(self, from_value=0.0, to_value=0.0, step=0.0):
        self.from_value, self.to_value, self.step = from_value, to_value, step


class SetParametersResult(_Msg):
    def __init__(self, successful=False, reason=""):
        self.successful, self.reason = successful, reason


@dataclass
class Parameter:
    name: str
    value: object


class Publisher:
    def __init__(self, msg_type, topic, qos):
        self.msg_type, self.topic, self.qos, self.sent = msg_type, topic, qos, []

    def publish(self, msg):
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.topic}: a {type(msg).__name__} on a {self.msg_type.__name__} publisher")
        if not STATE.ok:
            raise RuntimeError("publish after the context was shut down")
        self.sent.append(msg)


class Clock:
    def now(self):
        t = STATE.time
        return types.SimpleNamespace(nanoseconds=int(round(t * 1e9)),
                                     to_msg=lambda: Time(int(t), int(round((t - int(t)) * 1e9))))


class Logger:
    def __init__(self):
        self.lines = []

    def info(self, msg, **kw):
        self.lines.append(("info", msg))

    def warning(self, msg, **kw):
        self.lines.append(("warning", msg))


class Node:
    def __init__(self, name, automatically_declare_parameters_from_overrides=False):
        self.name = name
        self.params, self.descriptors, self.callbacks = {}, {}, []
        self.pubs, self.subs, self.timers = {}, {}, []
        self.logger, self.clock = Logger(), Clock()
        STATE.nodes.append(self)

    def declare_parameter(self, name, value, descriptor=None):
        if name in self.params:
            raise RuntimeError(f"parameter {name} declared twice")
        over = STATE.overrides.get(name, value)
        if type(value) in (int, float) and type(over) in (int, float) and type(over) is not type(value):
            raise TypeError(f"parameter {name}: override of type {type(over).__name__}, declared {type(value).__name__}")
        self.params[name] = Parameter(name, over)
        self.descriptors[name] = descriptor or ParameterDescriptor()
        return self.params[name]

    def get_parameter(self, name):
        return self.params[name]

    def get_name(self):
        return self.name

    def add_on_set_parameters_callback(self, cb):
        self.callbacks.append(cb)

    def set_parameters(self, params):
        results = []
        for p in params:
            if self.descriptors[p.name].read_only:
                results.append(SetParametersResult(False, f"parameter {p.name} is read-only"))
                continue
            res = SetParametersResult(True)
            for cb in self.callbacks:
                res = cb([p])
                if not res.successful:
                    break
            if res.successful:
                self.params[p.name] = Parameter(p.name, p.value)
            results.append(res)
        return results

    def create_publisher(self, msg_type, topic, qos):
        self.pubs[topic] = Publisher(msg_type, topic, qos)
        return self.pubs[topic]

    def create_subscription(self, msg_type, topic, cb, qos):
        self.subs[topic] = (msg_type, cb, qos)

    def create_timer(self, period, cb):
        self.timers.append((period, cb))

    def get_clock(self):
        return self.clock

    def get_logger(self):
        return self.logger

    def destroy_node(self):
        self.destroyed = True


class KeyValue(_Msg):
    def __init__(self, key="", value=""):
        self.key, self.value = key, value


class DiagnosticStatus(_Msg):
    OK, WARN, ERROR, STALE = b"\x00", b"\x01", b"\x02", b"\x03"

    def __init__(self):
        self.level, self.name, self.message, self.hardware_id, self.values = b"\x00", "", "", "", []


class DiagnosticArray(_Msg):
    def __init__(self):
        self.header, self.status = Header(), []


class LifecycleNode(Node):
    """rclpy.lifecycle.LifecycleNode's transitions, run synchronously: each calls the node's ``on_<transition>``
    and records the state it reached."""

    def __init__(self, name, **kw):
        super().__init__(name, **kw)
        self.lifecycle_state = "unconfigured"

    def _transition(self, name, to):
        res = getattr(self, f"on_{name}")(None)
        if res == TransitionCallbackReturn.SUCCESS:
            self.lifecycle_state = to
        return res

    def trigger_configure(self):
        return self._transition("configure", "inactive")

    def trigger_activate(self):
        return self._transition("activate", "active")

    def trigger_deactivate(self):
        return self._transition("deactivate", "inactive")

    def trigger_cleanup(self):
        return self._transition("cleanup", "unconfigured")

    def trigger_shutdown(self):
        return self._transition("shutdown", "finalized")


class TransitionCallbackReturn:
    SUCCESS, FAILURE, ERROR = "success", "failure", "error"


@dataclass
class _State:
    ok: bool = False
    time: float = 0.0
    overrides: dict = field(default_factory=dict)
    nodes: list = field(default_factory=list)
    on_spin: object = None  # called with the node at each spin_once
    shutdowns: int = 0
    init_kwargs: dict = field(default_factory=dict)
    transforms: object = None  # callable (target, source) -> transform, or None: no transform


STATE = _State()


class ExternalShutdownException(Exception):
    pass


class Buffer:
    def lookup_transform(self, target, source, time):
        if STATE.transforms is None:
            raise LookupError(f"no transform {target} -> {source}")
        return STATE.transforms(target, source)


def install(overrides: dict):
    """Put the stand-in modules in ``sys.modules`` (fresh state, with these parameter overrides)."""
    global STATE
    STATE = _State(overrides=dict(overrides))
    m = {}

    def mod(name, **attrs):
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        m[name] = module
        return module

    rclpy = mod("rclpy", init=lambda args=None, **kw: (setattr(STATE, "ok", True), STATE.init_kwargs.update(kw)),
                ok=lambda: STATE.ok, shutdown=lambda: (setattr(STATE, "ok", False),
                                                        setattr(STATE, "shutdowns", STATE.shutdowns + 1)),
                spin_once=_spin_once)
    rclpy.node = mod("rclpy.node", Node=Node)
    rclpy.lifecycle = mod("rclpy.lifecycle", LifecycleNode=LifecycleNode, TransitionCallbackReturn=TransitionCallbackReturn)
    rclpy.qos = mod("rclpy.qos", QoSProfile=lambda **kw: types.SimpleNamespace(**kw),
                    DurabilityPolicy=types.SimpleNamespace(TRANSIENT_LOCAL="transient_local", VOLATILE="volatile"),
                    qos_profile_sensor_data=types.SimpleNamespace(name="sensor_data"))
    rclpy.executors = mod("rclpy.executors", ExternalShutdownException=ExternalShutdownException)
    rclpy.signals = mod("rclpy.signals", SignalHandlerOptions=types.SimpleNamespace(NO="no", ALL="all"))
    rclpy.time = mod("rclpy.time", Time=lambda **kw: types.SimpleNamespace(**kw))
    mod("diagnostic_msgs")
    mod("diagnostic_msgs.msg", DiagnosticArray=DiagnosticArray, DiagnosticStatus=DiagnosticStatus, KeyValue=KeyValue)
    mod("geometry_msgs")
    mod("geometry_msgs.msg", Twist=Twist, TwistStamped=TwistStamped, PoseStamped=PoseStamped)
    mod("nav_msgs")
    mod("nav_msgs.msg", Odometry=Odometry, Path=Path)
    mod("sensor_msgs")
    mod("sensor_msgs.msg", LaserScan=LaserScan)
    mod("std_msgs")
    mod("std_msgs.msg", String=String)
    mod("rcl_interfaces")
    mod("rcl_interfaces.msg", ParameterDescriptor=ParameterDescriptor, SetParametersResult=SetParametersResult,
        FloatingPointRange=FloatingPointRange)
    mod("tf2_ros", Buffer=Buffer, TransformListener=lambda buffer, node: object())
    sys.modules.update(m)
    for name in [n for n in sys.modules if n == "smc_tune_ros" or n.startswith("smc_tune_ros.")]:
        del sys.modules[name]  # (the node module is imported again against these modules)
    return STATE


def _spin_once(node, timeout_sec=None):
    if STATE.on_spin is not None:
        STATE.on_spin(node)


def odometry(x, y, psi):
    import math

    msg = Odometry()
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(psi / 2), math.cos(psi / 2)
    return msg


def transform(x, y, psi, t):
    import math

    return types.SimpleNamespace(header=types.SimpleNamespace(stamp=Time(int(t), int(round((t % 1) * 1e9)))),
                                 transform=types.SimpleNamespace(
                                     translation=Vector3(x=x, y=y),
                                     rotation=Quaternion(z=math.sin(psi / 2), w=math.cos(psi / 2))))
