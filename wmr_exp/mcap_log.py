"""signals.mcap: every signal of a run in one MCAP file, written while the run runs.

``SignalLog`` receives the engine's blocks of signal rows (``simulate(..., on_chunk=log.write)``)
and writes each block as one zstd-compressed MCAP chunk, flushed to the operating system at once:
a run killed with SIGKILL leaves a file whose complete chunks a streaming reader recovers
(``mcap_io.read_topics(path, recover=True)``); ``close`` writes the run summary and the indexes.

Encoding: every per-sample topic is a CDR message (message encoding ``cdr``, as in ROS 2 bags)
with a ROS 2 message definition per channel (schema encoding ``ros2msg``).  The signal topics
(``TOPICS``) carry every name of ``closedloop.SIGNALS`` exactly once (field names in lower case,
``msg_field``), bit for bit, so the file reads back to the same table as ``SimResult.frame()``;
``/tf``, ``/viz/robot`` and ``/viz/reference`` are Foxglove's ``FrameTransform`` and
``PoseInFrame`` (as ``foxglove_msgs`` types) for its 3D panel, and ``/viz/scene`` its
``SceneUpdate`` as JSON with a JSON schema (its path lists grow, so it is not of fixed size).
Timestamps are nanoseconds of simulation time.

Speed: every per-sample message has a fixed size, so a chunk's records are the rows of one byte
matrix, filled column by column from the signal matrix (no per-value formatting); the few scene
updates are spliced in.  The file layout is written here directly (it is small and specified);
the tests read every file with two independent readers, the ``mcap`` package and ``@mcap/core``.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zstandard

from . import closedloop as cl

FILE_NAME = "signals.mcap"
PROFILE = ""  # no profile: the ros2 profile needs every channel in ROS 2 encoding, and /viz/scene is JSON
LIBRARY = "wmr_exp.mcap_log"
FORMAT_VERSION = 2  # of the topic layout below (1: JSON signal topics); stored in the "wmr_exp.mcap" metadata record

# ---- topics ------------------------------------------------------------------------------------
# Field descriptions (units) of the signals; they go into the channel schemas.
DESCRIPTIONS = {
    "t": "simulation time [s]",
    "x": "robot position x [m]", "y": "robot position y [m]", "theta": "robot heading θ [rad]",
    "x_d": "reference x_d [m]", "y_d": "reference y_d [m]", "theta_d": "reference heading θ_d [rad]",
    "v_r": "reference linear velocity v_r [m/s]", "w_r": "reference angular velocity ω_r [rad/s]",
    "e_x": "pose error e_x in the robot frame [m]", "e_y": "pose error e_y in the robot frame [m]",
    "e_theta": "heading error e_θ = θ_d − θ, in [−π, π) [rad]",
    "v": "linear velocity v [m/s]", "w": "angular velocity ω [rad/s]",
    "v_d": "desired linear velocity v_d of the kinematic law (15) [m/s]",
    "w_d": "desired angular velocity ω_d of (15) [rad/s]",
    "v_d_dot": "dv_d/dt [m/s²]", "w_d_dot": "dω_d/dt [rad/s²]",
    "e_v": "velocity error e_v = v − v_d [m/s]", "e_w": "velocity error e_ω = ω − ω_d [rad/s]",
    "tau_1": "total torque command τ, wheel 1 [N m]", "tau_2": "total torque command τ, wheel 2 [N m]",
    "tau_c_1": "disturbance compensation τ_c = −g⁻¹d̂, wheel 1 [N m]", "tau_c_2": "τ_c, wheel 2 [N m]",
    "tau_f_1": "feedforward τ_f = g⁻¹η̇_d, wheel 1 [N m]", "tau_f_2": "τ_f, wheel 2 [N m]",
    "tau_o_1": "optimal term τ_o, wheel 1 [N m]", "tau_o_2": "τ_o, wheel 2 [N m]",
    "tau_pe_1": "probing signal (37), wheel 1 [N m]", "tau_pe_2": "probing signal (37), wheel 2 [N m]",
    "tau_applied_1": "torque the plant receives (after saturation and hold), wheel 1 [N m]",
    "tau_applied_2": "torque the plant receives, wheel 2 [N m]",
    "saturated_1": "wheel 1 torque at the limit plant.tau_max", "saturated_2": "wheel 2 torque at the limit",
    "tau_d_1": "input disturbance τ_d, wheel 1 [N m]", "tau_d_2": "input disturbance τ_d, wheel 2 [N m]",
    "d_1": "matched disturbance d = −g τ_d, linear channel [m/s²]",
    "d_2": "matched disturbance d, angular channel [rad/s²]",
    "d_hat_1": "observer estimate d̂, linear channel [m/s²]", "d_hat_2": "observer estimate d̂, angular channel [rad/s²]",
    "d_err_1": "d̂ − d, linear channel [m/s²]: the observer's error when the model is exact (under plant "
               "mismatch d̂ estimates d_lumped)", "d_err_2": "estimation error d̂ − d, angular channel [rad/s²]",
    "d_lumped_1": "lumped disturbance η̇ − g_nom τ_applied that d̂ estimates, linear channel [m/s²] "
                  "(= d when the controller's model is exact)",
    "d_lumped_2": "lumped disturbance η̇ − g_nom τ_applied, angular channel [rad/s²]",
    "Wc_0": "critic weight Ŵc[0] (e_v²)", "Wc_1": "critic weight Ŵc[1] (e_v e_ω)", "Wc_2": "critic weight Ŵc[2] (e_ω²)",
    "Wa_0": "actor weight Ŵa[0]", "Wa_1": "actor weight Ŵa[1]", "Wa_2": "actor weight Ŵa[2]",
    **{f"Gamma_{i}{j}": f"gain matrix Γ[{i},{j}] of the critic's least-squares law" for i in range(3) for j in range(3)},
    "Gamma_norm": "Frobenius norm ‖Γ‖_F",
    "delta": "HJB (Bellman) residual δ (units of the running cost)", "V_hat": "critic value V̂ = Ŵcᵀ Φ(e_η)",
    "cost_rate": "running cost e_ηᵀ Q e_η + τ_oᵀ R τ_o (integrand of (27))",
    "V1": "kinematic Lyapunov function V1 of (16)",
    "x_m": "measured x (with sensor noise) [m]", "y_m": "measured y [m]", "theta_m": "measured heading [rad]",
    "v_m": "measured linear velocity [m/s]", "w_m": "measured angular velocity [rad/s]",
    "e_v_m": "velocity error from the measurements [m/s]", "e_w_m": "angular velocity error from the measurements [rad/s]",
    "constraint_drift": "non-holonomic constraint drift ẋ sin θ − ẏ cos θ of the integrated state [m/s]",
    "lambda": "constraint force λ (Lagrangian plant model) [N]",
    # the MLP learner's own signals (/learner/mlp; wmr_exp/mlp.py, RobotMLP.COLUMNS)
    "mlp_loss_critic": "critic loss of the tick's step", "mlp_loss_actor": "actor loss of the tick's step",
    "mlp_delta": "HJB residual δ at the live error (units of the running cost)",
    "mlp_V_hat": "critic value V̂ at the live error", "mlp_norm_critic": "L2 norm of the critic's parameters",
    "mlp_norm_actor": "L2 norm of the actor's parameters",
    "mlp_V_err": "value error ‖V̂ − eᵀPe‖/‖eᵀPe‖ on an 11×11 grid of the box, every 20 ticks (NaN between)",
}

# Fields computed here from the signals (not columns of closedloop.SIGNALS).
DERIVED = ("saturated_1", "saturated_2", "d_err_1", "d_err_2", "Gamma_norm")
BOOLEAN = ("saturated_1", "saturated_2")


@dataclass(frozen=True)
class Topic:
    name: str
    schema: str
    fields: tuple[str, ...]  # after "t"
    title: str


_GAMMA = tuple(f"Gamma_{i}{j}" for i in range(3) for j in range(3))
TOPICS: tuple[Topic, ...] = (
    Topic("/robot/pose", "wmr_exp.RobotPose", ("x", "y", "theta"), "true pose q (measured: /robot/measured)"),
    Topic("/robot/reference", "wmr_exp.Reference", ("x_d", "y_d", "theta_d", "v_r", "w_r"),
          "reference pose q_d and reference velocities"),
    Topic("/robot/errors", "wmr_exp.PoseErrors", ("e_x", "e_y", "e_theta"), "kinematic errors"),
    Topic("/robot/velocity", "wmr_exp.Velocity",
          ("v", "w", "v_d", "w_d", "v_d_dot", "w_d_dot", "e_v", "e_w"),
          "velocity η, desired η_d and its rate, error e_η"),
    Topic("/control/torque", "wmr_exp.Torque",
          ("tau_1", "tau_2", "tau_c_1", "tau_c_2", "tau_f_1", "tau_f_2", "tau_o_1", "tau_o_2",
           "tau_pe_1", "tau_pe_2", "tau_applied_1", "tau_applied_2", "saturated_1", "saturated_2"),
          "torque command τ = τ_c + τ_f + τ_o + probing, applied torque and saturation"),
    Topic("/observer/disturbance", "wmr_exp.Disturbance",
          ("tau_d_1", "tau_d_2", "d_1", "d_2", "d_hat_1", "d_hat_2", "d_err_1", "d_err_2",
           "d_lumped_1", "d_lumped_2"),
          "disturbance τ_d, matched d, the observer estimate d̂ and the lumped disturbance it estimates"),
    Topic("/learner/critic", "wmr_exp.Learner",
          ("Wc_0", "Wc_1", "Wc_2", "Wa_0", "Wa_1", "Wa_2", *_GAMMA, "Gamma_norm",
           "delta", "V_hat", "cost_rate"),
          "actor-critic state: Ŵc, Ŵa, Γ, HJB residual δ, V̂, running cost"),
    Topic("/kinematics/lyapunov", "wmr_exp.Lyapunov", ("V1",), "kinematic Lyapunov function V1"),
    Topic("/robot/measured", "wmr_exp.Measurements", ("x_m", "y_m", "theta_m", "v_m", "w_m", "e_v_m", "e_w_m"),
          "what the controller measures (pose and velocity, with sensor noise) and the velocity error"),
    Topic("/robot/constraint", "wmr_exp.Constraint", ("constraint_drift", "lambda"),
          "non-holonomic constraint: drift of the integrated state and constraint force"),
)
OTHER_TOPIC = "/signals/other"  # any signal no topic above names (none today) lands here


def path_stride(n_samples: int, path_points: int) -> int:
    """Samples between a scene path's points: the smallest stride whose paths, with the current
    sample that ends one between stride points, never exceed ``path_points`` (at sample k a path
    holds ceil(k / stride) + 1 points)."""
    return max(1, math.ceil((n_samples - 1) / (path_points - 1)))


def learner_topic(fields) -> Topic:
    """The topic of an external controller's own signals (the MLP learner's ``mlp_*`` columns,
    :attr:`engine.SimResult.extra`), written once its run ends (``SignalLog.write_columns``)."""
    return Topic("/learner/mlp", "wmr_exp.MlpLearner", tuple(fields),
                 "the MLP learner's own signals: losses, parameter norms, HJB residual, value and its error")


def signal_topics() -> tuple[Topic, ...]:
    """The signal topics, with a catch-all for SIGNALS names no topic lists (so none is lost)."""
    named = {f for tp in TOPICS for f in tp.fields}
    rest = tuple(s for s in cl.SIGNALS if s != "t" and s not in named)
    return TOPICS + ((Topic(OTHER_TOPIC, "wmr_exp.OtherSignals", rest, "other signals"),) if rest else ())


TF_TOPIC, ROBOT_TOPIC, REFERENCE_TOPIC, SCENE_TOPIC = "/tf", "/viz/robot", "/viz/reference", "/viz/scene"
WORLD_FRAME, ROBOT_FRAME = "world", "robot"


# ---- signal topic schemas (ROS 2 .msg text, CDR messages) -------------------------------------
# The signal topics are flat records of float64 (and two bool flags): CDR (XCDR1, little endian)
# makes every message a fixed-size binary record, so a chunk's messages are assembled from the
# signal matrix by array copies, with no per-value text formatting, and values (NaN, ±inf
# included) are stored bit for bit.  ROS 2 field names are lower case ([a-z][a-z0-9_]*), so a
# signal's field is its name in lower case (``msg_field``); the "wmr_exp.mcap" metadata record
# keeps the signal names.
CDR_LE = b"\x00\x01\x00\x00"  # encapsulation header: plain CDR, little endian
PACKAGE = "wmr_exp"


def msg_field(name: str) -> str:
    return name.lower()


def msg_type(tp: Topic) -> str:
    """ROS 2 type name of a signal topic's schema, e.g. ``wmr_exp/msg/RobotPose``."""
    return f"{PACKAGE}/msg/{tp.schema.split('.')[-1]}"


def _signal_msg(tp: Topic) -> str:
    lines = [f"# {tp.title}", f"float64 t  # {DESCRIPTIONS['t']}"]
    for f in tp.fields:
        lines.append(f"{'bool' if f in BOOLEAN else 'float64'} {msg_field(f)}  # {DESCRIPTIONS.get(f, f)}")
    return "\n".join(lines) + "\n"


#: a ROS 2 message field name: a lower-case letter, then lower-case letters, digits and single
#: underscores, not ending in one
FIELD_NAME = re.compile(r"[a-z](?!.*__)[a-z0-9_]*(?<!_)")


def _check_fields(tp: Topic) -> None:
    names = ["t", *map(msg_field, tp.fields)]
    bools = [f in BOOLEAN for f in tp.fields]
    if len(set(names)) != len(names) or any(not FIELD_NAME.fullmatch(n) for n in names):
        raise ValueError(f"{tp.name}: fields {names} are not distinct ROS 2 field names")
    if bools != sorted(bools):  # flags after the float64s: no alignment padding in the record
        raise ValueError(f"{tp.name}: bool fields must come last")


_PRIMITIVES = {"float64": "<f8", "int32": "<i4", "uint32": "<u4", "bool": "u1"}


class CdrLayout:
    """A CDR message of fixed size: ``items`` are (type, value) in field order, a type of
    ``_PRIMITIVES`` or ``"string"``; a value is a column name (str: filled per sample from the
    columns given to ``fill``) or a constant (float, int; a string field's text).  Each field is
    aligned to its size from the start of the payload (after the 4-byte encapsulation header),
    as XCDR1 requires; a string is its uint32 length (with the terminating NUL) and its bytes."""

    def __init__(self, items: list[tuple[str, object]]):
        body, slots = bytearray(), []
        for kind, value in items:
            if kind == "string":
                text = str(value).encode() + b"\0"
                body += bytes(-len(body) % 4) + struct.pack("<I", len(text)) + text
                continue
            dtype = np.dtype(_PRIMITIVES[kind])
            body += bytes(-len(body) % dtype.itemsize)
            if isinstance(value, str):
                slots.append((4 + len(body), dtype, value))
                body += bytes(dtype.itemsize)
            else:
                body += np.array(value, dtype=dtype).tobytes()
        self.template = np.frombuffer(CDR_LE + bytes(body), dtype=np.uint8)
        self.size = self.template.shape[0]
        self.slots = slots



class RowPlan:
    """The message records of one sample on every per-sample channel, back to back: one row of
    ``width`` bytes, the constant parts (record opcode, length and channel, CDR headers, constant
    fields) from a template and the rest filled from columns.  Every per-sample channel has one
    message per sample, so they share the sequence numbers.

    The filled bytes are the fields of a structured view of the rows: each run of same-typed
    slots at consecutive offsets (a message's float64 fields, its two time stamps) is one
    sub-array field, assigned from its columns in one strided copy (numpy handles the unaligned
    offsets).  Assignment casts as ``astype`` does (bool flags to one byte, time stamps to
    unsigned)."""

    def __init__(self, records: list[tuple[int, CdrLayout]]):
        template, slots = bytearray(), []
        for cid, layout in records:
            at = len(template)
            template += struct.pack("<BQH", OP_MESSAGE, 22 + layout.size, cid) + bytes(20) + layout.template.tobytes()
            head = [(_MSG_HEADER.fields[f][1], _MSG_HEADER.fields[f][0], name)
                    for f, name in (("seq", "seq"), ("lt", "ns"), ("pt", "ns"))]
            slots += [(at + off, dtype, name) for off, dtype, name in [*head, *((31 + o, d, n) for o, d, n in layout.slots)]]
        self.template = np.frombuffer(bytes(template), dtype=np.uint8)
        self.width = len(template)
        self.sizes = [31 + layout.size for _, layout in records]
        runs: list[list] = []  # [offset, dtype, [column names]]
        for off, dtype, name in sorted(slots, key=lambda s: s[0]):
            last = runs[-1] if runs else None
            if last is not None and last[1] == dtype and last[0] + dtype.itemsize * len(last[2]) == off:
                last[2].append(name)
            else:
                runs.append([off, dtype, [name]])
        self.runs = [(f"r{i}", names) for i, (_, _, names) in enumerate(runs)]
        self.dtype = np.dtype({"names": [f for f, _ in self.runs],
                               "formats": [d if len(nm) == 1 else (d, (len(nm),)) for _, d, nm in runs],
                               "offsets": [o for o, _, _ in runs], "itemsize": self.width})

    def fill(self, cols: dict[str, np.ndarray], n: int) -> np.ndarray:
        rows = np.empty((n, self.width), dtype=np.uint8)
        rows[:] = self.template
        rec = rows.view(self.dtype)[:, 0]
        for field, names in self.runs:
            if len(names) == 1:
                rec[field] = cols[names[0]]
            else:  # column by column into the strided field: no stacked copy in between
                dest = rec[field]
                for j, c in enumerate(names):
                    dest[:, j] = cols[c]
        return rows


def _signal_layout(tp: Topic) -> CdrLayout:
    return CdrLayout([("float64", "t"), *(("bool" if f in BOOLEAN else "float64", f) for f in tp.fields)])


# Foxglove's messages as ROS 2 types (foxglove_msgs, geometry_msgs): the definitions are those of
# Foxglove's schema generator without its comments (tests/js/check_mcap.mjs compares them).
_SEP = "=" * 80 + "\n"
_QUATERNION_MSG = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
FRAME_TRANSFORM_MSG = ("builtin_interfaces/Time timestamp\nstring parent_frame_id\nstring child_frame_id\n"
                       "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
                       + _SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n" + _SEP + _QUATERNION_MSG)
POSE_IN_FRAME_MSG = ("builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose pose\n"
                     + _SEP + "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
                     + _SEP + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n" + _SEP + _QUATERNION_MSG)


def _pose_items(x: str, y: str, qz: str, qw: str) -> list[tuple[str, object]]:
    """x, y, z = 0 and the quaternion (0, 0, qz, qw) of a heading about z."""
    return [("float64", x), ("float64", y), ("float64", 0.0),
            ("float64", 0.0), ("float64", 0.0), ("float64", qz), ("float64", qw)]


_STAMP_ITEMS = [("int32", "sec"), ("uint32", "nsec")]


# ---- JSON schemas of the Foxglove topics --------------------------------------------------------
def _obj(title: str, props: dict, required=None) -> dict:
    return {"title": title, "type": "object", "properties": props,
            "required": list(props) if required is None else required}


def _num(*names):
    return {n: {"type": "number"} for n in names}


_TIME = _obj("time", {"sec": {"type": "integer", "minimum": 0},
                      "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}})
_DURATION = _obj("duration", {"sec": {"type": "integer"},
                              "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}})
_VEC3 = _obj("foxglove.Vector3", _num("x", "y", "z"))
_QUAT = _obj("foxglove.Quaternion", _num("x", "y", "z", "w"))
_POSE = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj("foxglove.Color", _num("r", "g", "b", "a"))
_ARRAY = {"type": "array"}

_ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
    "lifetime": _DURATION, "frame_locked": {"type": "boolean"},
    "metadata": _ARRAY,
    "arrows": {"type": "array", "items": _obj("foxglove.ArrowPrimitive", {
        "pose": _POSE, **_num("shaft_length", "shaft_diameter", "head_length", "head_diameter"),
        "color": _COLOR})},
    "cubes": {"type": "array", "items": _obj("foxglove.CubePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})},
    "spheres": {"type": "array", "items": _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})},
    "cylinders": _ARRAY,
    "lines": {"type": "array", "items": _obj("foxglove.LinePrimitive", {
        "type": {"type": "integer", "enum": [0, 1, 2]}, "pose": _POSE, "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VEC3},
        "color": _COLOR, "colors": _ARRAY, "indices": _ARRAY})},
    "triangles": _ARRAY, "texts": _ARRAY, "models": _ARRAY})
SCENE_UPDATE_SCHEMA = _obj("foxglove.SceneUpdate", {"deletions": _ARRAY, "entities": {"type": "array", "items": _ENTITY}})


# ---- MCAP records (https://mcap.dev/spec) ------------------------------------------------------
MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = range(1, 9)
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
# A message record's fixed part: opcode, record length, channel id, sequence, log and publish time.
_MSG_HEADER = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("lt", "<u8"), ("pt", "<u8")])
assert _MSG_HEADER.itemsize == 31


def _str(v: str) -> bytes:
    b = v.encode()
    return struct.pack("<I", len(b)) + b


def _bytes4(b: bytes) -> bytes:
    return struct.pack("<I", len(b)) + b


def _str_map(d: dict[str, str]) -> bytes:
    return _bytes4(b"".join(_str(k) + _str(v) for k, v in d.items()))


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


class McapFile:
    """A chunked, indexed MCAP file written front to back (schemas, channels and metadata outside
    chunks, so a streaming reader of a truncated file knows them before the first chunk)."""

    def __init__(self, path: str | Path, *, zstd_level: int, fsync: bool):
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._fsync = fsync
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._pos = 0
        self._crc = 0
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self.message_count = 0
        self._t_start: int | None = None
        self._t_end = 0
        self._n_metadata = 0
        self.closed = False
        self.finished = False
        self._write(MAGIC + _record(OP_HEADER, _str(PROFILE) + _str(LIBRARY)))

    def _write(self, b: bytes) -> None:
        self._f.write(b)
        self._crc = zlib.crc32(b, self._crc)
        self._pos += len(b)

    def add_schema(self, name: str, data: dict | str) -> int:
        """A JSON schema (dict: encoding jsonschema) or a ROS 2 message definition (str: ros2msg)."""
        sid = len(self._schemas) + 1
        enc, text = ("ros2msg", data) if isinstance(data, str) else ("jsonschema", json.dumps(data, ensure_ascii=False))
        rec = _record(OP_SCHEMA, struct.pack("<H", sid) + _str(name) + _str(enc) + _bytes4(text.encode()))
        self._schemas.append(rec)
        self._write(rec)
        return sid

    def add_channel(self, topic: str, schema_id: int, encoding: str = "json") -> int:
        cid = len(self._channels) + 1
        rec = _record(OP_CHANNEL, struct.pack("<HH", cid, schema_id) + _str(topic) + _str(encoding) + _str_map({}))
        self._channels.append(rec)
        self._counts[cid] = 0
        self._write(rec)
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._pos
        rec = _record(OP_METADATA, _str(name) + _str_map(data))
        self._write(rec)
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, struct.pack("<QQ", offset, len(rec)) + _str(name)))
        self._n_metadata += 1

    def add_chunk(self, records: bytes | memoryview, channel: np.ndarray, log_time: np.ndarray,
                  offset: np.ndarray) -> None:
        """One chunk of message records; channel/log_time/offset describe each message in it."""
        n = channel.shape[0]
        if n == 0:
            return
        t0, t1 = int(log_time.min()), int(log_time.max())
        data = self._zstd.compress(records)
        body = (struct.pack("<QQQI", t0, t1, len(records), zlib.crc32(records)) + _str("zstd")
                + struct.pack("<Q", len(data)) + data)
        chunk_start = self._pos
        self._write(_record(OP_CHUNK, body))
        chunk_length = self._pos - chunk_start
        index_start, offsets = self._pos, []
        # one message index record per channel: (log time, offset) pairs in file order
        by_ch = np.argsort(channel, kind="stable")
        pairs = np.empty((n, 2), dtype="<u8")
        pairs[:, 0], pairs[:, 1] = log_time[by_ch], offset[by_ch]
        ids, starts, counts = np.unique(channel[by_ch], return_index=True, return_counts=True)
        for cid, a, c in zip(ids.tolist(), starts.tolist(), counts.tolist()):
            offsets.append(struct.pack("<HQ", cid, self._pos))
            self._write(_record(OP_MESSAGE_INDEX, struct.pack("<H", cid) + _bytes4(pairs[a:a + c].tobytes())))
            self._counts[cid] += c
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, struct.pack("<QQQQ", t0, t1, chunk_start, chunk_length)
                                           + _bytes4(b"".join(offsets)) + struct.pack("<Q", self._pos - index_start)
                                           + _str("zstd") + struct.pack("<QQ", len(data), len(records))))
        self.message_count += n
        self._t_start = t0 if self._t_start is None else min(self._t_start, t0)
        self._t_end = max(self._t_end, t1)

    def flush(self) -> None:
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())

    def finish(self) -> None:
        """Data end, summary (schemas, channels, statistics, chunk and metadata indexes, summary
        offsets), footer and closing magic."""
        self._write(_record(OP_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._pos
        groups = [(OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels)]
        stats = (struct.pack("<QHIIIIQQ", self.message_count, len(self._schemas), len(self._channels), 0,
                             self._n_metadata, len(self._chunk_indexes), self._t_start or 0, self._t_end)
                 + _bytes4(b"".join(struct.pack("<HQ", c, k) for c, k in self._counts.items())))
        groups += [(OP_STATISTICS, [_record(OP_STATISTICS, stats)]), (OP_CHUNK_INDEX, self._chunk_indexes),
                   (OP_METADATA_INDEX, self._metadata_indexes)]
        summary, offsets, at = [], [], summary_start
        for op, recs in groups:
            if recs:
                blob = b"".join(recs)
                summary.append(blob)
                offsets.append(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, at, len(blob))))
                at += len(blob)
        summary_offset_start = at
        section = b"".join(summary) + b"".join(offsets)
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(section))
        self._f.write(section + footer_head + struct.pack("<I", crc) + MAGIC)
        self.flush()
        self._f.close()
        self.closed = self.finished = True

    def abandon(self) -> None:
        if not self._f.closed:
            self._f.close()
        self.closed = True


# ---- formatting -----------------------------------------------------------------------------------
def _point(x: float, y: float) -> str:
    return f'{{"x":{_finite(x)!r},"y":{_finite(y)!r},"z":0}}'


def _finite(v: float) -> float:
    """Scene geometry only: a non-finite coordinate is drawn at 0 (the signal topics keep it)."""
    return float(v) if math.isfinite(v) else 0.0


def _color(r, g, b, a=1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


_IDENTITY = {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}
_ROBOT_COLOR, _REF_COLOR = _color(0.12, 0.47, 0.71), _color(1.0, 0.5, 0.05)


def _compact(obj) -> str:
    return json.dumps(obj, separators=(",", ":"))


_STAMP_TOKEN, _LINES_TOKEN = "@stamp@", "@lines@"  # slots in entity text


def _entity(frame: str, eid: str, *, frame_locked: bool, cubes=(), spheres=(), arrows=(), lines=False) -> tuple[str, ...]:
    """A SceneEntity as text pieces around its timestamp (and lines) slots; the growing path point
    lists are joined as text, never re-encoded."""
    text = _compact({"timestamp": _STAMP_TOKEN, "frame_id": frame, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
                     "frame_locked": frame_locked, "metadata": [], "arrows": list(arrows), "cubes": list(cubes),
                     "spheres": list(spheres), "cylinders": [], "triangles": [], "texts": [], "models": [],
                     "lines": _LINES_TOKEN if lines else []})
    return tuple(text.replace(f'"{_LINES_TOKEN}"', _LINES_TOKEN).replace(f'"{_STAMP_TOKEN}"', _STAMP_TOKEN)
                 .split(_STAMP_TOKEN))


def _line_pieces(color: dict, thickness: float) -> tuple[str, str]:
    return (f'[{{"type":0,"pose":{_compact(_IDENTITY)},"thickness":{thickness},"scale_invariant":false,"points":[',
            f'],"color":{_compact(color)},"colors":[],"indices":[]}}]')


_UP = {"x": 0, "y": 0, "z": 0, "w": 1}
_ROBOT_ENTITY = _entity(ROBOT_FRAME, "robot", frame_locked=True, cubes=[{
    "pose": {"position": {"x": 0, "y": 0, "z": 0.05}, "orientation": _UP}, "size": {"x": 0.3, "y": 0.24, "z": 0.1},
    "color": _color(0.12, 0.47, 0.71, 0.8)}], arrows=[{
        "pose": {"position": {"x": 0, "y": 0, "z": 0.11}, "orientation": _UP}, "shaft_length": 0.25,
        "shaft_diameter": 0.03, "head_length": 0.1, "head_diameter": 0.07, "color": _ROBOT_COLOR}])
_ROBOT_PATH = _entity(WORLD_FRAME, "path/robot", frame_locked=False, lines=True)
_REF_PATH = _entity(WORLD_FRAME, "path/reference", frame_locked=False, lines=True)
_ROBOT_LINE, _REF_LINE = _line_pieces(_ROBOT_COLOR, 0.02), _line_pieces(_REF_COLOR, 0.02)
_REF_ENTITY = _entity(WORLD_FRAME, "reference", frame_locked=False, spheres=["@marker@"])
_MARKER = _compact({"pose": {"position": "@position@", "orientation": _UP}, "size": {"x": 0.12, "y": 0.12, "z": 0.12},
                    "color": _REF_COLOR})


def _stamped(pieces: tuple[str, ...], stamp: str, lines: str = "") -> str:
    return stamp.join(pieces).replace(_LINES_TOKEN, lines)


_MAX_CHUNK_ROWS = 100_000  # an MCAP chunk holds at most this many samples


# ---- the run log ----------------------------------------------------------------------------------
class SignalLog:
    """Writes the rows of ``closedloop.SIGNALS`` handed to ``write`` as one MCAP chunk per call.

    ``dt`` is the sample period and ``n_samples`` the run's number of samples (it sets the path
    decimation of the scene); every ``decimation``-th sample is logged; a ``/viz/scene`` update
    every ``scene_period`` seconds holds robot and reference paths of at most ``path_points``
    points each.  ``tau_max`` (the torque limit, inf: none) defines the saturation flags.
    """

    def __init__(self, path: str | Path, *, dt: float, n_samples: int, decimation: int = 1,
                 tau_max: float = math.inf, scene_period: float = 0.5, path_points: int = 500,
                 zstd_level: int = 1, fsync: bool = False, background: bool = True):
        if decimation < 1:
            raise ValueError(f"logging.decimation must be >= 1, got {decimation}")
        if path_points < 2:
            raise ValueError(f"logging.path_points must be >= 2, got {path_points}")
        if not scene_period > 0:
            raise ValueError(f"logging.scene_period must be > 0 s, got {scene_period}")
        if not -7 <= zstd_level <= 22:
            raise ValueError(f"logging.zstd_level must be in -7..22, got {zstd_level}")
        self.path = Path(path)
        self.dt, self.decimation, self.tau_max = float(dt), int(decimation), float(tau_max)
        # scene updates fall on logged samples: a multiple of the decimation
        self.scene_stride = self.decimation * max(1, int(round(scene_period / dt / self.decimation)))
        self.path_stride = path_stride(n_samples, path_points)
        self.topics = signal_topics()
        self.non_finite = 0  # non-finite signal values seen (stored as they are)
        self.samples = 0  # samples logged
        self._k = 0  # samples received
        self._robot_path: list[str] = []
        self._ref_path: list[str] = []
        self._file = McapFile(self.path, zstd_level=zstd_level, fsync=fsync)
        # Formatting and compression (Arrow and zstd, which release the GIL) of block k run on a
        # worker thread while the engine (compiled nogil) computes block k+1.
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="signals.mcap") if background else None
        self._pending: Future | None = None
        self._error: BaseException | None = None
        self._ids = {}
        for tp in self.topics:
            _check_fields(tp)
            sid = self._file.add_schema(msg_type(tp), _signal_msg(tp))
            self._ids[tp.name] = self._file.add_channel(tp.name, sid, "cdr")
        sid = self._file.add_schema("foxglove_msgs/msg/FrameTransform", FRAME_TRANSFORM_MSG)
        self._ids[TF_TOPIC] = self._file.add_channel(TF_TOPIC, sid, "cdr")
        sid = self._file.add_schema("foxglove_msgs/msg/PoseInFrame", POSE_IN_FRAME_MSG)
        self._ids[ROBOT_TOPIC] = self._file.add_channel(ROBOT_TOPIC, sid, "cdr")
        self._ids[REFERENCE_TOPIC] = self._file.add_channel(REFERENCE_TOPIC, sid, "cdr")
        sid = self._file.add_schema("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA)
        self._ids[SCENE_TOPIC] = self._file.add_channel(SCENE_TOPIC, sid)
        self._seq = {cid: 0 for cid in self._ids.values()}
        # the per-sample channels, in record order within a sample: channel, message layout
        self._fixed = [(self._ids[tp.name], _signal_layout(tp)) for tp in self.topics] + [
            (self._ids[TF_TOPIC], CdrLayout([*_STAMP_ITEMS, ("string", WORLD_FRAME), ("string", ROBOT_FRAME),
                                             *_pose_items("x", "y", "qz", "qw")])),
            (self._ids[ROBOT_TOPIC], CdrLayout([*_STAMP_ITEMS, ("string", WORLD_FRAME), *_pose_items("x", "y", "qz", "qw")])),
            (self._ids[REFERENCE_TOPIC], CdrLayout([*_STAMP_ITEMS, ("string", WORLD_FRAME),
                                                    *_pose_items("x_d", "y_d", "qz_d", "qw_d")]))]
        self._plan = RowPlan(self._fixed)
        self._per_sample_seq = 0
        self._file.add_metadata("wmr_exp.mcap", {
            "format_version": str(FORMAT_VERSION), "dt": repr(self.dt), "decimation": str(self.decimation),
            "signals": json.dumps(list(cl.SIGNALS)),
            "topics": json.dumps({tp.name: list(tp.fields) for tp in self.topics})})
        self._file.flush()

    @classmethod
    def for_run(cls, path: str | Path, cfg, scenario) -> "SignalLog":
        """The log of one run, configured by the ``logging`` group; the resolved config is stored
        at once (a killed run's file still says what ran)."""
        from omegaconf import OmegaConf

        lc = cfg.logging
        if not float(lc.chunk) > 0:
            raise ValueError(f"logging.chunk must be > 0 s, got {lc.chunk}")
        log = cls(path, dt=scenario.dt, n_samples=scenario.n_samples, decimation=int(lc.decimation),
                  tau_max=scenario.true_plant.tau_max, scene_period=float(lc.scene_period),
                  path_points=int(lc.path_points), zstd_level=int(lc.zstd_level), fsync=bool(lc.fsync),
                  background=bool(lc.background))
        import yaml

        container = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        # libyaml's emitter when present: OmegaConf's pure-Python one takes ~30 ms a run
        dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
        text = yaml.dump(container, Dumper=dumper, sort_keys=False, default_flow_style=False)
        log.add_metadata("config", {"json": json.dumps(container), "yaml": text})
        return log

    @property
    def message_count(self) -> int:
        return self._file.message_count

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (string map), written now, between chunks."""
        self.drain()
        self._file.add_metadata(name, data)
        self._file.flush()

    def write(self, rows: np.ndarray) -> None:
        """Log a block of consecutive signal rows (layout closedloop.SIGNALS) as one chunk.

        With ``background`` the block is written on the worker thread and this returns at once,
        after the previous block is on disk: a killed run loses at most the block being written
        and the one being computed."""
        rows = np.array(rows, dtype=float, copy=True)  # the caller's buffer is not ours
        self.drain()
        if self._pool is None:
            self._guarded(rows)
        else:
            self._pending = self._pool.submit(self._guarded, rows)

    def write_all(self, signals: np.ndarray, *, chunk: float) -> None:
        """Log a finished run's signals in the blocks the engine would have handed over live
        (``chunk`` seconds each, the first one with the t = 0 sample extra): the same file.

        Written in this thread even with ``background``: there is no computation to overlap
        with, and handing each block to the worker made the whole write ~20% slower."""
        per = max(1, int(round(chunk / self.dt)))
        self.drain()
        start = 0
        while start < signals.shape[0]:
            end = start + per + (1 if start == 0 else 0)
            self._guarded(np.asarray(signals[start:end], dtype=float))
            start = end

    def write_columns(self, topic: Topic, t: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        """Log a finished run's controller-specific signals (an external controller's, e.g. the
        MLP learner's ``mlp_*``: known only once its run ends) as one more per-sample topic of
        float64 fields on the run's grid ``t``, decimated as the signal topics, in chunks after
        theirs (readers order messages by log time).  The "wmr_exp.mcap.columns" metadata record
        names the topic's fields as the signals they are."""
        self.drain()
        _check_fields(topic)
        sid = self._file.add_schema(msg_type(topic), _signal_msg(topic))
        cid = self._file.add_channel(topic.name, sid, "cdr")
        self._seq[cid] = 0
        self._file.add_metadata("wmr_exp.mcap.columns", {"topic": topic.name, "fields": json.dumps(list(topic.fields))})
        plan = RowPlan([(cid, _signal_layout(topic))])
        keep = np.flatnonzero(np.arange(len(t)) % self.decimation == 0)
        for start in range(0, len(keep), _MAX_CHUNK_ROWS):
            sel = keep[start:start + _MAX_CHUNK_ROWS]
            n = len(sel)
            ns = np.rint(np.asarray(t, dtype=float)[sel] * 1e9).astype(np.int64)
            cols = {name: np.asarray(columns[name], dtype=float)[sel] for name in topic.fields}
            cols.update(t=np.asarray(t, dtype=float)[sel], ns=ns, seq=(self._seq[cid] + np.arange(n)) % 2**32)
            self._seq[cid] += n
            rows = plan.fill(cols, n)
            self._file.add_chunk(memoryview(rows.reshape(-1)), np.full(n, cid, dtype=np.uint16),
                                 ns.astype(np.uint64), np.arange(n, dtype=np.int64) * plan.sizes[0])
        self._file.flush()

    def drain(self) -> dict:
        """Wait until every block handed to ``write`` is written; re-raises a writing error."""
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()
        return self.stats()

    def _guarded(self, rows: np.ndarray) -> None:
        try:
            self._write_block(rows)
        except BaseException as exc:
            self._error = exc
            raise

    def _write_block(self, rows: np.ndarray) -> None:
        m = rows.shape[0]
        if m == 0:
            return
        k = np.arange(self._k, self._k + m)
        self._k += m
        self._extend_paths(rows, k)
        keep = k % self.decimation == 0
        for start in range(0, int(keep.sum()), _MAX_CHUNK_ROWS):  # chunks stay far below 2 GiB
            sel, ks = rows[keep][start:start + _MAX_CHUNK_ROWS], k[keep][start:start + _MAX_CHUNK_ROWS]
            self._write_chunk(sel, ks)

    def _extend_paths(self, rows: np.ndarray, k: np.ndarray) -> None:
        on = k % self.path_stride == 0
        for x, y, xd, yd in rows[on][:, [cl.S_X, cl.S_Y, cl.S_XD, cl.S_YD]].tolist():
            self._robot_path.append(_point(x, y))
            self._ref_path.append(_point(xd, yd))

    def _columns(self, sel: np.ndarray, ns: np.ndarray) -> dict[str, np.ndarray]:
        """Every field the messages of these samples fill: the signals, the derived fields
        (``DERIVED``; flags as bool), time stamps and heading quaternions."""
        cols = {name: sel[:, j] for j, name in enumerate(cl.SIGNALS)}
        sat = np.isfinite(self.tau_max) & (np.abs(sel[:, cl.S_TAUA:cl.S_TAUA + 2]) >= self.tau_max)
        cols["saturated_1"], cols["saturated_2"] = sat[:, 0], sat[:, 1]
        cols["d_err_1"] = sel[:, cl.S_DHAT] - sel[:, cl.S_D]
        cols["d_err_2"] = sel[:, cl.S_DHAT + 1] - sel[:, cl.S_D + 1]
        cols["Gamma_norm"] = np.sqrt((sel[:, cl.S_GAM:cl.S_GAM + 9] ** 2).sum(axis=1))
        cols["sec"], cols["nsec"] = np.divmod(ns, 1_000_000_000)
        half, half_d = 0.5 * sel[:, cl.S_TH], 0.5 * sel[:, cl.S_THD]
        cols["qz"], cols["qw"], cols["qz_d"], cols["qw_d"] = np.sin(half), np.cos(half), np.sin(half_d), np.cos(half_d)
        return cols

    def _write_chunk(self, sel: np.ndarray, ks: np.ndarray) -> None:
        """One MCAP chunk: for each sample, its message on every per-sample channel (and the scene
        update, if one is due), in time order.  The per-sample records are fixed-size rows of one
        byte matrix, filled column by column; scene updates are spliced in after their sample."""
        n = sel.shape[0]
        self.samples += n
        finite = np.isfinite(sel)
        if not finite.all():
            self.non_finite += int((~finite).sum())
        ns = np.rint(sel[:, cl.S_T] * 1e9).astype(np.int64)
        cols = self._columns(sel, ns)
        cols["ns"], cols["seq"] = ns, (self._per_sample_seq + np.arange(n)) % 2**32
        self._per_sample_seq += n
        rows = self._plan.fill(cols, n)
        ids = [cid for cid, _ in self._fixed]
        entry = [np.full(n, size, dtype=np.int64) for size in self._plan.sizes]
        due = np.flatnonzero(ks % self.scene_stride == 0)
        if due.size:
            scid, parts, prev = self._ids[SCENE_TOPIC], [], 0
            scene = np.zeros(n, dtype=np.int64)
            for i in due.tolist():
                text = self._scene(int(ns[i]), int(ks[i]), sel[i]).encode()
                rec = struct.pack("<BQHIQQ", OP_MESSAGE, 22 + len(text), scid, self._seq[scid] % 2**32,
                                  int(ns[i]), int(ns[i])) + text
                self._seq[scid] += 1
                parts += [rows[prev:i + 1], rec]
                scene[i], prev = len(rec), i + 1
            parts.append(rows[prev:])
            data = memoryview(b"".join(parts))
            entry.append(scene)
            ids.append(scid)
        else:
            data = memoryview(rows.reshape(-1))
        sizes = np.stack(entry, axis=1).ravel()  # row-major: the order of the records
        present = sizes > 0
        offset = (np.cumsum(sizes) - sizes)[present]
        channel = np.tile(np.array(ids, dtype=np.uint16), n)[present]
        log_time = np.repeat(ns, len(ids))[present].astype(np.uint64)
        assert int(sizes.sum()) == len(data)
        self._file.add_chunk(data, channel, log_time, offset)
        self._file.flush()

    def _scene(self, ns: int, k: int, r: np.ndarray) -> str:
        """Robot (locked to its frame), a marker at q_d, and both paths up to this sample."""
        stamp = f'{{"sec":{ns // 1_000_000_000},"nsec":{ns % 1_000_000_000}}}'
        here_robot, here_ref = _point(float(r[cl.S_X]), float(r[cl.S_Y])), _point(float(r[cl.S_XD]), float(r[cl.S_YD]))
        tail = k % self.path_stride != 0  # the paths end at this sample
        robot_line = _ROBOT_LINE[0] + ",".join(self._robot_path[:self._path_len(k)] + ([here_robot] if tail else [])) + _ROBOT_LINE[1]
        ref_line = _REF_LINE[0] + ",".join(self._ref_path[:self._path_len(k)] + ([here_ref] if tail else [])) + _REF_LINE[1]
        marker = _MARKER.replace('"@position@"', here_ref)
        entities = [_stamped(_ROBOT_ENTITY, stamp), _stamped(_REF_ENTITY, stamp).replace('"@marker@"', marker),
                    _stamped(_ROBOT_PATH, stamp, robot_line), _stamped(_REF_PATH, stamp, ref_line)]
        return '{"deletions":[],"entities":[' + ",".join(entities) + "]}"

    def _path_len(self, k: int) -> int:
        """Number of path points at samples 0..k (points are taken every path_stride samples)."""
        return k // self.path_stride + 1

    def close(self, summary: dict | None = None) -> dict:
        """Wait for pending blocks, write the summary metadata record (if given) and finish the
        file (indexes, footer).  Returns ``stats()``.  After a writing error the file is finished
        if possible and left stream-readable otherwise; the error was raised by ``write``."""
        if self._file.closed:
            return self.stats()
        try:
            self.drain()
            if summary is not None:
                from .rundir import _clean

                clean = _clean(summary)
                self._file.add_metadata("summary", {"json": json.dumps(clean, allow_nan=False),
                                                    "status": str(clean.get("status", "")),
                                                    "reason": str(clean.get("reason", ""))})
            self._file.finish()
        except BaseException:
            self._file.abandon()
            if self._error is None:
                raise
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
        return self.stats()

    def abandon(self) -> None:
        """Close without finishing (the file stays a truncated, stream-readable MCAP)."""
        try:
            self.drain()
        except BaseException:  # noqa: BLE001  (abandoning: the error was raised by write)
            pass
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        self._file.abandon()

    def stats(self) -> dict:
        size = self.path.stat().st_size if self.path.exists() else 0
        return {"samples": self.samples, "messages": self.message_count, "bytes": size,
                "non_finite": self.non_finite, "finished": self._file.finished}

