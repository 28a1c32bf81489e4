"""gtsjax trajectory logs in MCAP: the writer, the (crash-tolerant) reader, and the exact metadata codec.

Layout of a log (docs/logging.md has the full table):

  /track               foxglove.SceneUpdate   once, at the first time stamp: surface, boundaries,
                                              racing line, start line (frame "world")
  /scene/cars          foxglove.SceneUpdate   every step: one cube per active car (ego red)
  /tf                  foxglove.FrameTransforms every step: world -> car0 .. carN
  /ego/lidar           foxglove.LaserScan     every step: the ego's 72 beams (frame "car0")
  /car/<i>/state       gtsjax.CarState (JSON) every step and car: pose, velocity, commands,
                                              contacts, progress, laps
  /ego/step            gtsjax.EgoStep (JSON)  every step: the ego's action and reward
  /episode             gtsjax.Episode (JSON)  at each episode start

Episodes follow one another in log time (episode e starts EPISODE_GAP_S after the previous one
ended). Step k of an episode has log time start_ns + k * dt.

Metadata records (mcap metadata maps str -> str; structured values are JSON):
  gtsjax.run      format, versions, seed, scenario, drivers/policy identity, env config, CLI config
  gtsjax.track    the complete Track pytree (every array, exact, base64 little-endian) + summary
  gtsjax.params   every other leaf of EnvParams (vehicle, reward, scenario, driver, max_steps), exact
  gtsjax.vehicle  the vehicle parameters as readable numbers (a copy, for people and Foxglove)

Floats in JSON messages are float32 values printed by Python's repr of the float64 that holds them:
reading them back and casting to float32 gives the exact recorded bits. inf (no lap yet) is null;
a non-finite ego action or reward is null too, with 'nan', 'inf' or '-inf' in the message's
`nonfinite` object (JSON has no such numbers, and Foxglove's parser rejects Python's NaN token).

Reading: `read_log(path)` returns every complete message. A truncated or corrupt file (a killed
recorder, a partial copy) is read record by record; everything complete is recovered and
`RecordedLog.problem` holds one sentence saying what was wrong and what came back.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import math
import struct
import time
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "gtsjax-log/1"
EPISODE_GAP_S = 1.0
WORLD_FRAME = "world"

TOPIC_TRACK = "/track"
TOPIC_CARS = "/scene/cars"
TOPIC_TF = "/tf"
TOPIC_LIDAR = "/ego/lidar"
TOPIC_EGO = "/ego/step"
TOPIC_EPISODE = "/episode"


def car_topic(i: int) -> str:
    return f"/car/{i}/state"


def car_frame(i: int) -> str:
    return f"car{i}"


# Per-car fields of gtsjax.CarState, with their dtypes once read back into arrays (T, C).
CAR_FIELDS: dict[str, Any] = {
    "x": np.float32, "y": np.float32, "yaw": np.float32,
    "vx": np.float32, "vy": np.float32, "yaw_rate": np.float32, "steer": np.float32,
    "speed": np.float32, "steer_cmd": np.float32, "throttle_cmd": np.float32,
    "wall_contact": np.float32, "car_contact": np.float32,
    "s": np.float32, "progress": np.float32, "laps": np.int32,
    "lap_clock": np.float32, "last_lap": np.float32, "best_lap": np.float32,
    "active": np.bool_,
}
EGO_FIELDS: dict[str, Any] = {"reward": np.float32, "action_steer": np.float32,
                              "action_throttle": np.float32}

_NUM = {"type": "number"}
_OPT_NUM = {"type": ["number", "null"]}
CAR_STATE_SCHEMA = {
    "title": "gtsjax.CarState",
    "description": "One car at one control step. Units SI; frame 'world' (x east, y north); "
                   "yaw rad CCW from +x; body velocity vx forward, vy left.",
    "type": "object",
    "properties": {
        "episode": {"type": "integer"}, "step": {"type": "integer"},
        "t": {"type": "number", "description": "time since the episode start, s"},
        "car": {"type": "integer", "description": "0 = the ego"}, "ego": {"type": "boolean"},
        "active": {"type": "boolean"},
        "x": _NUM, "y": _NUM, "yaw": _NUM, "vx": _NUM, "vy": _NUM,
        "yaw_rate": _NUM, "steer": {"type": "number", "description": "road-wheel angle, rad"},
        "speed": _NUM,
        "steer_cmd": {"type": "number", "description": "steering command of the step that led here, rad"},
        "throttle_cmd": {"type": "number", "description": "throttle (+) / brake (-) command, [-1, 1]"},
        "wall_contact": {"type": "number", "description": "1 if the car touched a wall this step"},
        "car_contact": {"type": "number", "description": "1 if the car touched a car this step"},
        "s": {"type": "number", "description": "centre-line arc length, m"},
        "progress": {"type": "number", "description": "progress since the episode start, m"},
        "laps": {"type": "integer"}, "lap_clock": {"type": "number", "description": "s since the line"},
        "last_lap": _OPT_NUM, "best_lap": _OPT_NUM,
    },
}
EGO_STEP_SCHEMA = {
    "title": "gtsjax.EgoStep",
    "description": "The ego's action (as given to the env, before clipping) and the reward of the step.",
    "type": "object",
    "properties": {"episode": {"type": "integer"}, "step": {"type": "integer"}, "t": _NUM,
                   "reward": _OPT_NUM, "action_steer": _OPT_NUM, "action_throttle": _OPT_NUM,
                   "nonfinite": {"type": "object", "additionalProperties": {"type": "string"},
                                 "description": "the fields that are null because their value was not "
                                                "finite: 'nan', 'inf' or '-inf' (JSON has no such numbers)"}},
}
EPISODE_SCHEMA = {
    "title": "gtsjax.Episode",
    "description": "Start of an episode.",
    "type": "object",
    "properties": {"episode": {"type": "integer"}, "steps": {"type": "integer"},
                   "n_cars": {"type": "integer"}, "dt": _NUM, "scenario": {"type": "string"},
                   "seed": {"type": "integer"}},
}


class LogReadError(ValueError):
    """A file that is not a gtsjax MCAP log at all (nothing recoverable); one-line message."""


# ---------------------------------------------------------------------------- exact array codec
def encode_array(a) -> dict:
    """An array as JSON-able {"dtype", "shape", "b64"}: the exact little-endian bytes."""
    a = np.asarray(a)
    le = a.astype(a.dtype.newbyteorder("<"), copy=False)
    return {"dtype": a.dtype.str.lstrip("<>|=") if a.dtype.kind != "b" else "bool",
            "shape": list(a.shape), "b64": base64.b64encode(np.ascontiguousarray(le).tobytes()).decode()}


def decode_array(d: dict) -> np.ndarray:
    dt = np.dtype("bool") if d["dtype"] == "bool" else np.dtype("<" + d["dtype"]) \
        if d["dtype"][0] in "fiuc" else np.dtype(d["dtype"])
    raw = base64.b64decode(d["b64"])
    return np.frombuffer(raw, dtype=dt).reshape(d["shape"]).astype(dt.newbyteorder("="))


def _f(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


_NONFINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


def _ego_value(d: dict, f: str) -> float:
    """An /ego/step field as written: null with its 'nan', 'inf' or '-inf' in `nonfinite`."""
    v = d[f]
    if v is not None:
        return v
    nonfinite = d.get("nonfinite")
    return _NONFINITE.get(nonfinite.get(f) if isinstance(nonfinite, dict) else None, math.nan)


# ---------------------------------------------------------------------------- foxglove messages
def _fg():
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.TriangleListPrimitive_pb2 import TriangleListPrimitive
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    return dict(Color=Color, CubePrimitive=CubePrimitive, FrameTransform=FrameTransform,
                FrameTransforms=FrameTransforms, LaserScan=LaserScan, LinePrimitive=LinePrimitive,
                Point3=Point3, Pose=Pose, Quaternion=Quaternion, SceneEntity=SceneEntity,
                SceneUpdate=SceneUpdate, TriangleListPrimitive=TriangleListPrimitive, Vector3=Vector3)


EGO_RGBA = (0.9, 0.1, 0.1, 1.0)
OPP_RGBA = (0.15, 0.35, 0.9, 1.0)
CAR_HEIGHT = 1.4


def _ts(ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    t = Timestamp()
    t.FromNanoseconds(int(ns))
    return t


def track_scene(geom: dict, t_ns: int):
    """foxglove.SceneUpdate with the track: surface, both boundaries, racing line, start line.
    geom: xy, left, right, racing (N, 2) numpy arrays."""
    P = _fg()
    left, right, racing = geom["left"], geom["right"], geom["racing"]
    n = len(left)
    pts = np.empty((2 * n, 3), np.float64)
    pts[0::2, :2], pts[1::2, :2], pts[:, 2] = left, right, 0.0
    i = np.arange(n)
    j = (i + 1) % n
    tri = np.stack([2 * i, 2 * i + 1, 2 * j, 2 * j, 2 * i + 1, 2 * j + 1], -1).reshape(-1)
    ent = P["SceneEntity"](timestamp=_ts(t_ns), frame_id=WORLD_FRAME, id="track", frame_locked=True)
    ent.triangles.append(P["TriangleListPrimitive"](
        points=[P["Point3"](x=p[0], y=p[1], z=p[2]) for p in pts],
        color=P["Color"](r=0.35, g=0.35, b=0.38, a=1.0), indices=tri.tolist()))

    def loop(xy, rgba, z=0.05, thick=0.4):
        return P["LinePrimitive"](type=1, thickness=thick, scale_invariant=False,
                                  points=[P["Point3"](x=p[0], y=p[1], z=z) for p in xy],
                                  color=P["Color"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]))

    ent.lines.append(loop(left, (0.95, 0.95, 0.95, 1.0)))
    ent.lines.append(loop(right, (0.95, 0.95, 0.95, 1.0)))
    ent.lines.append(loop(racing, (1.0, 0.8, 0.1, 1.0), z=0.06, thick=0.25))
    ent.lines.append(P["LinePrimitive"](
        type=0, thickness=0.6, points=[P["Point3"](x=left[0, 0], y=left[0, 1], z=0.07),
                                       P["Point3"](x=right[0, 0], y=right[0, 1], z=0.07)],
        color=P["Color"](r=0.0, g=0.9, b=0.3, a=1.0)))
    return P["SceneUpdate"](entities=[ent])


def _quat_z(yaw: float):
    return math.cos(0.5 * yaw), math.sin(0.5 * yaw)  # (w, z)


class _Encoders:
    """Builds the per-step protobuf messages (kept apart so the writer loop stays readable)."""

    def __init__(self, car_size: tuple[float, float], lidar_angles: np.ndarray, lidar_range: float):
        self.P = _fg()
        self.size = car_size
        self.a0, self.a1 = float(lidar_angles[0]), float(lidar_angles[-1])
        self.range = float(lidar_range)

    def cars(self, t_ns, x, y, yaw, active):
        P = self.P
        ents = []
        ts = _ts(t_ns)
        for i in range(len(x)):
            if not active[i]:
                continue
            w, z = _quat_z(yaw[i])
            rgba = EGO_RGBA if i == 0 else OPP_RGBA
            ent = P["SceneEntity"](timestamp=ts, frame_id=WORLD_FRAME, id=f"car{i}")
            ent.cubes.append(P["CubePrimitive"](
                pose=P["Pose"](position=P["Vector3"](x=x[i], y=y[i], z=0.5 * CAR_HEIGHT),
                               orientation=P["Quaternion"](w=w, z=z)),
                size=P["Vector3"](x=self.size[0], y=self.size[1], z=CAR_HEIGHT),
                color=P["Color"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])))
            ents.append(ent)
        return P["SceneUpdate"](entities=ents)

    def tf(self, t_ns, x, y, yaw, active):
        P = self.P
        ts = _ts(t_ns)
        out = P["FrameTransforms"]()
        for i in range(len(x)):
            if not active[i]:
                continue
            w, z = _quat_z(yaw[i])
            out.transforms.append(P["FrameTransform"](
                timestamp=ts, parent_frame_id=WORLD_FRAME, child_frame_id=car_frame(i),
                translation=P["Vector3"](x=x[i], y=y[i], z=0.0), rotation=P["Quaternion"](w=w, z=z)))
        return out

    def lidar(self, t_ns, ranges):
        P = self.P
        return P["LaserScan"](timestamp=_ts(t_ns), frame_id=car_frame(0),
                              pose=P["Pose"](position=P["Vector3"](z=0.5),
                                             orientation=P["Quaternion"](w=1.0)),
                              start_angle=self.a0, end_angle=self.a1, ranges=ranges)


# ---------------------------------------------------------------------------- writer
class LogWriter:
    """Writes one gtsjax log. Use as a context manager; `flush()` makes everything so far durable
    against a killed process (the open MCAP chunk is closed and written)."""

    def __init__(self, path, metadata: dict[str, dict[str, str]], n_cars: int, car_size,
                 lidar_angles, lidar_range: float, dt: float, chunk_size: int = 1 << 20):
        from mcap.writer import CompressionType, Writer
        from mcap_protobuf.schema import register_schema

        import gtsjax

        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=f"gtsjax {gtsjax.__version__}")
        self.n_cars, self.dt = int(n_cars), float(dt)
        self._enc = _Encoders(tuple(float(v) for v in car_size), np.asarray(lidar_angles), lidar_range)
        P = self._enc.P
        sid = {name: register_schema(self._w, cls) for name, cls in
               (("scene", P["SceneUpdate"]), ("tf", P["FrameTransforms"]), ("scan", P["LaserScan"]))}
        js = {s["title"]: self._w.register_schema(s["title"], "jsonschema", json.dumps(s).encode())
              for s in (CAR_STATE_SCHEMA, EGO_STEP_SCHEMA, EPISODE_SCHEMA)}
        ch = self._w.register_channel
        self._ch = {
            TOPIC_TRACK: ch(TOPIC_TRACK, "protobuf", sid["scene"]),
            TOPIC_CARS: ch(TOPIC_CARS, "protobuf", sid["scene"]),
            TOPIC_TF: ch(TOPIC_TF, "protobuf", sid["tf"]),
            TOPIC_LIDAR: ch(TOPIC_LIDAR, "protobuf", sid["scan"]),
            TOPIC_EGO: ch(TOPIC_EGO, "json", js["gtsjax.EgoStep"]),
            TOPIC_EPISODE: ch(TOPIC_EPISODE, "json", js["gtsjax.Episode"]),
        }
        self._car_ch = [ch(car_topic(i), "json", js["gtsjax.CarState"]) for i in range(self.n_cars)]
        for name, rec in metadata.items():
            self._w.add_metadata(name, {k: str(v) for k, v in rec.items()})
        self.n_messages = 0
        self._seq: dict[int, int] = {}
        self._closed = False

    # -- low level
    def _add(self, ch: int, t_ns: int, data: bytes):
        seq = self._seq.get(ch, 0)
        self._seq[ch] = seq + 1
        self._w.add_message(ch, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)
        self.n_messages += 1

    def write_track(self, geom: dict, t_ns: int):
        self._add(self._ch[TOPIC_TRACK], t_ns, track_scene(geom, t_ns).SerializeToString())

    def write_episode_start(self, t_ns: int, info: dict):
        self._add(self._ch[TOPIC_EPISODE], t_ns, json.dumps(info).encode())

    def write_frames(self, episode: int, step0: int, start_ns: int, cars: dict, ego: dict, lidar):
        """Frames of one episode: cars[f] (K, C) arrays for f in CAR_FIELDS, ego[f] (K,) arrays,
        lidar (K, B). Step k of the block is episode step step0 + k."""
        K = len(lidar)
        cols = {f: np.asarray(cars[f]).tolist() for f in CAR_FIELDS}
        egos = {f: np.asarray(ego[f]).tolist() for f in EGO_FIELDS}
        lid = np.asarray(lidar).tolist()
        dt_ns = int(round(self.dt * 1e9))
        enc = self._enc
        for k in range(K):
            step = step0 + k
            t_ns = start_ns + step * dt_ns
            t = round(step * self.dt, 6)
            x, y, yaw, act = cols["x"][k], cols["y"][k], cols["yaw"][k], cols["active"][k]
            self._add(self._ch[TOPIC_CARS], t_ns, enc.cars(t_ns, x, y, yaw, act).SerializeToString())
            self._add(self._ch[TOPIC_TF], t_ns, enc.tf(t_ns, x, y, yaw, act).SerializeToString())
            self._add(self._ch[TOPIC_LIDAR], t_ns, enc.lidar(t_ns, lid[k]).SerializeToString())
            e = {"episode": episode, "step": step, "t": t}
            for f in EGO_FIELDS:  # a policy's action can be NaN; JSON (and Foxglove) take no NaN token
                v = egos[f][k]
                e[f] = _f(v)
                if e[f] is None:
                    e.setdefault("nonfinite", {})[f] = repr(float(v))
            self._add(self._ch[TOPIC_EGO], t_ns, json.dumps(e).encode())
            for i in range(self.n_cars):
                m = {"episode": episode, "step": step, "t": t, "car": i, "ego": i == 0}
                for f in CAR_FIELDS:
                    v = cols[f][k][i]
                    m[f] = _f(v) if isinstance(v, float) else v
                self._add(self._car_ch[i], t_ns, json.dumps(m).encode())

    def flush(self):
        self._w.flush()

    def close(self):
        if not self._closed:
            self._closed = True
            self._w.finish()
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------------- reader
@dataclasses.dataclass
class EpisodeLog:
    """One episode read back. T = number of recorded steps (the reset state is step 0)."""

    index: int
    step: np.ndarray  # (T,) int
    t: np.ndarray  # (T,) s since the episode start
    log_time_ns: np.ndarray  # (T,)
    cars: dict[str, np.ndarray]  # field -> (T, C)
    ego: dict[str, np.ndarray]  # field -> (T,)
    lidar: np.ndarray  # (T, B) float32
    info: dict  # the gtsjax.Episode message

    @property
    def n_steps(self) -> int:
        return len(self.step)

    @property
    def n_cars(self) -> int:
        return self.cars["x"].shape[1] if self.cars else 0


@dataclasses.dataclass
class RecordedLog:
    path: str
    metadata: dict[str, dict[str, Any]]  # name -> {key: JSON-decoded where it parses, else str}
    episodes: list[EpisodeLog]
    n_messages: int
    problem: str | None  # one sentence when the file was truncated or corrupt
    topics: dict[str, int]  # topic -> message count
    track_scene: Any = None  # the decoded /track SceneUpdate (protobuf) or None
    lidar_angles: tuple[float, float] | None = None

    @property
    def run(self) -> dict:
        return self.metadata.get("gtsjax.run", {})


def _decode_meta(rec: dict[str, str]) -> dict[str, Any]:
    out = {}
    for k, v in rec.items():
        try:
            out[k] = json.loads(v)
        except (ValueError, TypeError):
            out[k] = v
    return out


_MAGIC = b"\x89MCAP0\r\n"


def _iter_records(data: bytes):
    """Yield (kind, record) for every complete, valid top-level record and every record inside
    complete chunks, then at most one ("problem", text). Framing comes from each record's length
    field, so a corrupt chunk is skipped and reading goes on with the next record."""
    from mcap import records as R
    from mcap.data_stream import ReadDataStream
    from mcap.stream_reader import breakup_chunk

    readers = {R.Opcode.SCHEMA: R.Schema, R.Opcode.CHANNEL: R.Channel, R.Opcode.CHUNK: R.Chunk,
               R.Opcode.METADATA: R.Metadata, R.Opcode.HEADER: R.Header, R.Opcode.FOOTER: R.Footer,
               R.Opcode.ATTACHMENT: R.Attachment, R.Opcode.DATA_END: R.DataEnd,
               R.Opcode.MESSAGE: R.Message}
    n = len(data)
    if n < 8 or data[:8] != _MAGIC:
        yield "fatal", "not an MCAP file (missing MCAP magic bytes at the start)"
        return
    pos = 8
    bad_chunks = 0
    while True:
        if pos == n:
            yield "problem", f"truncated: the file ends after {n} bytes without a footer"
            return
        if pos + 9 > n:
            yield "problem", f"truncated: the file ends inside a record header at byte {pos}"
            return
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > n:
            what = "chunk" if op == R.Opcode.CHUNK else "record"
            yield "problem", (f"truncated: the last {what} (at byte {pos}, {length} bytes) is cut off "
                              f"after {n - pos - 9} bytes")
            return
        body = data[pos + 9:end]
        cls = readers.get(op)
        if cls is not None:
            try:
                stream = ReadDataStream(io.BytesIO(body))
                rec = R.Message.read(stream, length) if op == R.Opcode.MESSAGE else cls.read(stream)
                if op == R.Opcode.CHUNK:
                    for r in breakup_chunk(rec, validate_crc=True):
                        yield "record", r
                else:
                    yield "record", rec
                    if op == R.Opcode.FOOTER:
                        if data[end:end + 8] != _MAGIC:
                            yield "problem", "corrupt: the footer is not followed by the MCAP magic"
                        elif bad_chunks:
                            yield "problem", f"corrupt: {bad_chunks} chunk(s) failed their checks and were skipped"
                        return
            except Exception as e:  # noqa: BLE001 - any parse failure of one record is reported once
                if op == R.Opcode.CHUNK:
                    bad_chunks += 1
                else:
                    yield "problem", f"corrupt: record at byte {pos} cannot be parsed ({type(e).__name__})"
                    return
        elif op == 0:  # 0x00 is no record type; other unknown ones (0x80-0xFF: private) are skipped, as the spec says
            yield "problem", f"corrupt: unknown record type 0x{op:02x} at byte {pos}"
            return
        pos = end


def read_log(path, strict: bool = False) -> RecordedLog:
    """Read a gtsjax log. Recovers every complete message of a truncated or corrupt file and sets
    `problem` (or raises LogReadError when `strict`). Raises LogReadError when nothing is readable."""
    from mcap_protobuf.decoder import DecoderFactory

    from mcap.records import Channel, Message, Metadata, Schema

    p = Path(path)
    data = p.read_bytes()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    meta: dict[str, dict] = {}
    problem = None
    per_topic: dict[str, list] = {}
    n_msgs = 0
    fatal = None
    for kind, rec in _iter_records(data):
        if kind == "fatal":
            fatal = rec
            break
        if kind == "problem":
            problem = rec
            break
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            meta[rec.name] = _decode_meta(rec.metadata)
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                continue
            per_topic.setdefault(ch.topic, []).append(rec)
            n_msgs += 1
    if fatal is not None:
        raise LogReadError(f"{p}: {fatal}")
    if n_msgs == 0 and "gtsjax.run" not in meta:
        raise LogReadError(f"{p}: no complete gtsjax data in this file" + (f" ({problem})" if problem else ""))
    if problem is not None:
        problem = f"{p}: {problem}; recovered {n_msgs} complete messages"
        if strict:
            raise LogReadError(problem)

    pb = DecoderFactory()

    def decode_pb(topic, msgs):
        ch = channels[msgs[0].channel_id]
        dec = pb.decoder_for(ch.message_encoding, schemas[ch.schema_id])
        return [dec(m.data) for m in msgs]

    track = None
    if per_topic.get(TOPIC_TRACK):
        track = decode_pb(TOPIC_TRACK, per_topic[TOPIC_TRACK][:1])[0]

    # Assemble episodes from the JSON channels: keep only steps for which every car's state, the
    # ego step and the scan are all present (a cut chunk can end mid-step).
    ep_info = {}
    for m in per_topic.get(TOPIC_EPISODE, []):
        d = json.loads(m.data)
        ep_info[d["episode"]] = d
    ego_rows: dict[tuple[int, int], dict] = {}
    for m in per_topic.get(TOPIC_EGO, []):
        d = json.loads(m.data)
        ego_rows[(d["episode"], d["step"])] = (m.log_time, d)
    n_cars = max((int(t.split("/")[2]) + 1 for t in per_topic if t.startswith("/car/")), default=0)
    if "gtsjax.run" in meta:
        n_cars = max(n_cars, int(meta["gtsjax.run"].get("n_cars", n_cars)))
    car_rows: list[dict] = [dict() for _ in range(n_cars)]
    for i in range(n_cars):
        for m in per_topic.get(car_topic(i), []):
            d = json.loads(m.data)
            car_rows[i][(d["episode"], d["step"])] = d
    lidar_rows = {}
    angles = None
    scans = per_topic.get(TOPIC_LIDAR, [])
    if scans:
        dec_scans = decode_pb(TOPIC_LIDAR, scans)
        angles = (dec_scans[0].start_angle, dec_scans[0].end_angle)
        by_time = {m.log_time: s for m, s in zip(scans, dec_scans)}
        for key, (lt, _) in ego_rows.items():
            if lt in by_time:
                lidar_rows[key] = np.asarray(by_time[lt].ranges, np.float32)
    keys = sorted(k for k in ego_rows if k in lidar_rows and all(k in r for r in car_rows))
    episodes = []
    for e in sorted({k[0] for k in keys}):
        ks = [k for k in keys if k[0] == e]
        cars = {}
        for f, dt in CAR_FIELDS.items():
            col = [[car_rows[i][k][f] for i in range(n_cars)] for k in ks]
            if dt is np.float32:
                arr = np.array([[np.inf if v is None else v for v in row] for row in col], np.float64)
                cars[f] = arr.astype(np.float32)
            else:
                cars[f] = np.array(col, dtype=dt)
        ego = {f: np.array([_ego_value(ego_rows[k][1], f) for k in ks], np.float64).astype(dt)
               for f, dt in EGO_FIELDS.items()}
        episodes.append(EpisodeLog(
            index=e, step=np.array([k[1] for k in ks], np.int64),
            t=np.array([ego_rows[k][1]["t"] for k in ks], np.float64),
            log_time_ns=np.array([ego_rows[k][0] for k in ks], np.int64),
            cars=cars, ego=ego, lidar=np.stack([lidar_rows[k] for k in ks]),
            info=ep_info.get(e, {"episode": e})))
    return RecordedLog(path=str(p), metadata=meta, episodes=episodes, n_messages=n_msgs,
                       problem=problem, topics={t: len(v) for t, v in per_topic.items()},
                       track_scene=track, lidar_angles=angles)


def now_ns() -> int:
    return time.time_ns()
