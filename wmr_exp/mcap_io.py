"""Read a run's ``signals.mcap`` back into pandas.

    read_topics(path)    -> {topic: DataFrame}   one frame per topic: column "t" [s] and the
                                                 message fields flattened ("pose.position.x")
    read_signals(path)   -> DataFrame            one row per logged sample, columns exactly
                                                 closedloop.SIGNALS, then an MLP run's mlp_*
                                                 (as SimResult.frame())
    read_metadata(path)  -> {name: dict}         "config" and "summary" (decoded JSON), the
                                                 writer's "wmr_exp.mcap" record and, for an MLP
                                                 run, "wmr_exp.mcap.columns" (its own fields)

By default the file must be finished (footer, summary, statistics) and every CRC is checked
(summary, data section, each chunk).  ``recover=True`` reads it as a stream instead and returns
everything up to the first incomplete record: what a run killed mid-way left behind.  Anything
unreadable raises ``McapReadError``.

The records are parsed here (a few lines per record type of the MCAP spec; the `mcap` package's
readers decode ~10x slower); CDR messages (ROS 2 definitions) decode as one structured array per
topic, flat JSON messages (files of format 1) by Arrow's JSON reader.  The tests check every
file against independent readers: the `mcap` package with `mcap_ros2`'s decoder, and
`@mcap/core` with Foxglove's ROS 2 decoder.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.json as pa_json
import zstandard

from . import closedloop as cl
from .mcap_log import (MAGIC, OP_CHANNEL, OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_MESSAGE, OP_METADATA,
                       OP_SCHEMA, OP_STATISTICS, msg_field, signal_topics)


class McapReadError(Exception):
    """The file is not a readable signals.mcap (missing, corrupt, or unfinished without recover)."""


def _scan(path: str | Path, recover: bool):
    """(channels {id: (topic, JSON schema)}, messages [(channel id, log_time, data)], metadata
    [(name, dict)]) of the file, all CRCs checked."""
    path = Path(path)
    if not path.is_file():
        raise McapReadError(f"{path}: no such file")
    data = path.read_bytes()
    try:
        if data[:8] != MAGIC:
            raise McapReadError(f"{path}: not an MCAP file (bad magic)")
        end = complete_prefix(data)
        expected = None
        if not recover:
            expected = _check_summary(data, end, path)
        channels, messages, metadata, data_end = _walk(data, end)
        if not recover:
            if not data_end:
                raise McapReadError(f"{path}: no data end record")
            if expected is not None and expected != len(messages):
                raise McapReadError(f"{path}: statistics say {expected} messages, read {len(messages)}")
    except McapReadError:
        raise
    except (ValueError, KeyError, IndexError, struct.error, zstandard.ZstdError) as exc:
        raise McapReadError(f"{path}: unreadable MCAP ({type(exc).__name__}: {exc})") from exc
    return channels, messages, metadata


def complete_prefix(data: bytes) -> int:
    """Length of the part of an MCAP byte string made of whole top-level records (all of it for a
    finished file): a file cut anywhere reads as a stream up to there."""
    if data[:8] != MAGIC:
        raise McapReadError("not an MCAP file (bad magic)")
    pos, n = 8, len(data)
    while pos + 9 <= n:
        op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > n:
            break
        pos += 9 + length
        if op == OP_FOOTER and data[pos:pos + 8] == MAGIC:
            return pos + 8
    return pos


def _check_summary(data: bytes, end: int, path) -> int | None:
    """A finished file: footer and closing magic, summary CRC; returns the statistics' count."""
    foot = len(data) - 8 - 29
    # a killed writer leaves whole records (each chunk is written at once): without the closing
    # magic, a byte that happens to read as the footer's opcode says nothing
    if end != len(data) or foot < 8 or data[foot] != OP_FOOTER or data[-8:] != MAGIC:
        raise McapReadError(f"{path}: the file was not finished (no footer: a killed run?); "
                            "recover=True (read_signals, read_topics, read_metadata) reads what is there")
    summary_start, _, summary_crc = struct.unpack_from("<QQI", data, foot + 9)
    if summary_crc and zlib.crc32(data[summary_start or foot:foot + 25]) != summary_crc:
        raise McapReadError(f"{path}: summary CRC mismatch")
    pos = summary_start or foot
    while summary_start and pos < foot:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == OP_STATISTICS:
            return struct.unpack_from("<Q", data, pos + 9)[0]
        pos += 9 + length
    return None


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _string_map(buf, pos: int) -> dict[str, str]:
    (n,) = struct.unpack_from("<I", buf, pos)
    out, p, stop = {}, pos + 4, pos + 4 + n
    while p < stop:
        k, p = _string(buf, p)
        v, p = _string(buf, p)
        out[k] = v
    return out


def _walk(data: bytes, end: int):
    """The records of the data section in [8, end): schemas, channels, messages (also inside
    chunks, each checked against its CRC) and metadata.  Returns whether the data end was seen
    (and its data-section CRC checked)."""
    schemas: dict[int, tuple[str, bytes]] = {}
    channels: dict[int, tuple[str, object]] = {}
    messages: list[tuple[int, int, memoryview]] = []
    metadata: list[tuple[str, dict]] = []
    unpack = struct.unpack_from
    view = memoryview(data)

    def records(buf, pos, stop, top):
        while pos + 9 <= stop:
            op, length = unpack("<BQ", buf, pos)
            body, nxt = pos + 9, pos + 9 + length
            if op == OP_MESSAGE:
                cid, _, lt, _ = unpack("<HIQQ", buf, body)
                messages.append((cid, lt, buf[body + 22:nxt]))
            elif op == OP_SCHEMA:
                (sid,) = unpack("<H", buf, body)
                _, p = _string(buf, body + 2)
                enc, p = _string(buf, p)
                (n,) = unpack("<I", buf, p)
                schemas[sid] = (enc, bytes(buf[p + 4:p + 4 + n]))
            elif op == OP_CHANNEL:
                cid, sid = unpack("<HH", buf, body)
                topic, p = _string(buf, body + 4)
                encoding, _ = _string(buf, p)
                channels[cid] = (topic, _schema(encoding, *schemas.get(sid, ("", b""))))
            elif top and op == OP_CHUNK:
                _chunk(buf, body)
            elif top and op == OP_METADATA:
                name, p = _string(buf, body)
                metadata.append((name, _string_map(buf, p)))
            elif top and op == OP_DATA_END:
                (crc,) = unpack("<I", buf, body)
                if crc and zlib.crc32(view[:pos]) != crc:
                    raise McapReadError("data section CRC mismatch")
                return True
            pos = nxt
        return False

    def _chunk(buf, body):
        _, _, size, crc = unpack("<QQQI", buf, body)
        compression, p = _string(buf, body + 28)
        (n,) = unpack("<Q", buf, p)
        raw = buf[p + 8:p + 8 + n]
        if compression == "zstd":
            raw = zstandard.ZstdDecompressor().decompress(raw, max_output_size=size)
        elif compression:
            raise McapReadError(f"chunk compression {compression!r} is not supported here")
        if len(raw) != size or (crc and zlib.crc32(raw) != crc):
            raise McapReadError("chunk CRC mismatch (corrupt chunk)")
        records(memoryview(raw), 0, len(raw), False)

    data_end = records(view, 8, end, True)
    return channels, messages, metadata, data_end


def _schema(encoding: str, schema_encoding: str, data: bytes):
    """How a channel's messages decode: a JSON schema (dict, or None without one) for JSON
    messages; ``Cdr`` for CDR messages of a flat ROS 2 definition; a string naming what is not
    readable here (raised when that topic is read)."""
    if encoding == "json":
        try:
            return json.loads(data) if schema_encoding == "jsonschema" and data else None
        except ValueError:
            return None
    if encoding == "cdr" and schema_encoding == "ros2msg":
        return Cdr.parse(data.decode("utf-8", "replace"))
    return f"message encoding {encoding!r} with schema encoding {schema_encoding!r} is not supported here"


_CDR_TYPES = {"float64": "<f8", "float32": "<f4", "int64": "<i8", "uint64": "<u8", "int32": "<i4",
              "uint32": "<u4", "int16": "<i2", "uint16": "<u2", "int8": "i1", "uint8": "u1", "byte": "u1",
              "char": "u1", "bool": "?"}
_BUILTIN = {"builtin_interfaces/Time": [("sec", "int32"), ("nanosec", "uint32")],
            "builtin_interfaces/Duration": [("sec", "int32"), ("nanosec", "uint32")]}


class Cdr:
    """A ROS 2 message definition (``ros2msg`` text: fields of primitive types, strings and
    nested types, no arrays) flattened to its leaf fields ("pose.position.x"), and its CDR
    decoding: each field aligned to its size from the start of the payload (after the 4-byte
    encapsulation header); a string is a uint32 length (with the terminating NUL) and its bytes.
    Messages of one layout (every file this project writes) decode as one structured array."""

    def __init__(self, leaves: list[tuple[str, str]]):
        self.leaves = leaves  # (path, type): a key of _CDR_TYPES or "string"

    @classmethod
    def parse(cls, text: str) -> "Cdr | str":
        sections = text.split("\n" + "=" * 80 + "\n")
        types: dict[str, list[tuple[str, str]]] = {}
        main = None
        for sec in sections:
            name, fields = None, []
            for line in sec.splitlines():
                line = line.split("#", 1)[0].strip()
                if not line:
                    continue
                if line.startswith("MSG:"):
                    name = line[4:].strip()
                    continue
                parts = line.split()
                if len(parts) != 2 or "=" in line or "[" in parts[0] or "<" in parts[0]:
                    return f"ROS 2 field {line!r} (a constant, an array or a bounded type) is not supported here"
                fields.append((parts[1], parts[0]))
            if name is None:
                main = fields
            else:
                types[name] = fields
                types.setdefault(name.replace("/msg/", "/"), fields)
        leaves: list[tuple[str, str]] = []

        def walk(fields, prefix, depth):
            for fname, kind in fields:
                if kind in _CDR_TYPES or kind == "string":
                    leaves.append((prefix + fname, kind))
                    continue
                sub = _BUILTIN.get(kind) or types.get(kind) or types.get(kind.replace("/msg/", "/"))
                if sub is None or depth > 32:
                    raise KeyError(kind)
                walk(sub, f"{prefix}{fname}.", depth + 1)

        try:
            walk(main or [], "", 0)
        except KeyError as exc:
            return f"ROS 2 type {exc.args[0]!r} has no definition in the schema"
        return cls(leaves)

    def _layout(self, msg) -> list[tuple[str, str, int, int]] | None:
        """(path, type, offset, size) of every field of this message (string sizes from the
        message itself); None if the message is too short."""
        out, at = [], 4
        for path, kind in self.leaves:
            if kind == "string":
                at += -(at - 4) % 4
                if at + 4 > len(msg):
                    return None
                (n,) = struct.unpack_from("<I", msg, at)
                out.append((path, kind, at, 4 + n))
                at += 4 + n
            else:
                size = np.dtype(_CDR_TYPES[kind]).itemsize
                at += -(at - 4) % size
                out.append((path, kind, at, size))
                at += size
        return out if at <= len(msg) else None

    def decode(self, topic: str, datas: list[bytes]) -> pd.DataFrame:
        if not datas:
            return pd.DataFrame({path: pd.Series(dtype=object if k == "string" else _CDR_TYPES[k])
                                 for path, k in self.leaves})
        size = len(datas[0])
        layout = self._layout(datas[0])
        if layout is None or any(len(d) != size for d in datas):
            raise McapReadError(f"{topic}: CDR messages do not match their definition (or differ in size)")
        raw = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(-1, size)
        if not (raw[:, :4] == np.frombuffer(b"\x00\x01\x00\x00", dtype=np.uint8)).all():
            raise McapReadError(f"{topic}: a CDR message is not plain little-endian CDR")
        cols = {}
        for path, kind, at, n in layout:
            block = raw[:, at:at + n]
            if kind == "string":
                # same layout in every message: the strings' lengths agree (checked here)
                if not (block[:, :4] == block[0, :4]).all():
                    raise McapReadError(f"{topic}: CDR messages differ in layout (string {path})")
                if (block == block[0]).all():  # one text for all (frame ids)
                    cols[path] = [bytes(block[0, 4:]).rstrip(b"\0").decode("utf-8", "replace")] * len(block)
                else:
                    cols[path] = [bytes(r[4:]).rstrip(b"\0").decode("utf-8", "replace") for r in block]
            else:
                cols[path] = np.ascontiguousarray(block).view(_CDR_TYPES[kind]).ravel()
        return pd.DataFrame(cols)


_ARROW = {"number": pa.float64(), "integer": pa.int64(), "boolean": pa.bool_(), "string": pa.string()}


def _flat_arrow_schema(schema: dict | None) -> pa.Schema | None:
    """The Arrow schema of a channel whose JSON schema has only scalar fields (the signal topics);
    None for nested messages."""
    if not schema or schema.get("type") != "object" or not schema.get("properties"):
        return None
    fields = []
    for name, prop in schema["properties"].items():
        kinds = prop.get("type")
        kinds = [k for k in (kinds if isinstance(kinds, list) else [kinds]) if k != "null"]
        if len(kinds) != 1 or kinds[0] not in _ARROW:
            return None
        fields.append(pa.field(name, _ARROW[kinds[0]]))
    return pa.schema(fields)


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _decode(topic: str, schema: dict | None, datas: list[bytes]) -> pd.DataFrame:
    """Messages of one topic to a frame: CDR by its fixed layout; flat JSON schemas by Arrow's JSON
    reader with the schema's types (numbers to float64, null to NaN), any other JSON by json with
    nested fields flattened."""
    if isinstance(schema, Cdr):
        return schema.decode(topic, datas)
    if isinstance(schema, str):
        raise McapReadError(f"{topic}: {schema}")
    arrow = _flat_arrow_schema(schema)
    if arrow is not None:
        opts = pa_json.ParseOptions(explicit_schema=arrow, unexpected_field_behavior="error")
        try:
            table = pa_json.read_json(io.BytesIO(b"\n".join(datas)), parse_options=opts,
                                      read_options=pa_json.ReadOptions(block_size=1 << 24))
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise McapReadError(f"{topic}: a message does not match its schema ({exc})") from exc
        return table.to_pandas()
    try:
        recs = json.loads(b"[" + b",".join(datas) + b"]")
    except ValueError as exc:
        raise McapReadError(f"{topic}: a message is not valid JSON ({exc})") from exc
    flat = [_flatten(r) for r in recs] if any(isinstance(v, dict) for v in recs[0].values()) else recs
    return pd.DataFrame.from_records(flat).apply(_nullable_floats)


def read_topics(path: str | Path, *, topics: list[str] | None = None, recover: bool = False) -> dict[str, pd.DataFrame]:
    """One DataFrame per topic (or per topic in ``topics``), rows in log-time order: column "t"
    (the message's log time in seconds, unless the message has its own "t") and every message
    field, nested fields flattened with dots; null (non-finite) values read as NaN."""
    return _read(path, topics, recover)[0]


def _layout(metadata) -> tuple[dict[str, list[str]], list[str]]:
    """Signal topics -> fields, and the signal list, as the file records them (else this version's)."""
    for name, data in metadata:
        if name == "wmr_exp.mcap" and "topics" in data and "signals" in data:
            return json.loads(data["topics"]), json.loads(data["signals"])
    return {tp.name: list(tp.fields) for tp in signal_topics()}, list(cl.SIGNALS)


def _extra_topics(metadata) -> dict[str, list[str]]:
    """Topics of a controller's own signals (``SignalLog.write_columns``) -> their signal names."""
    return {data["topic"]: json.loads(data["fields"]) for name, data in metadata
            if name == "wmr_exp.mcap.columns" and "topic" in data and "fields" in data}


def _read(path, topics, recover, *, signal_topics_only=False):
    channels, messages, metadata = _scan(path, recover)
    if signal_topics_only:
        topics = list(_layout(metadata)[0]) + list(_extra_topics(metadata))
    by_channel: dict[int, list[tuple[int, bytes]]] = defaultdict(list)
    for cid, lt, data in messages:
        if cid not in channels:
            raise McapReadError(f"{path}: message on unknown channel {cid}")
        if topics is None or channels[cid][0] in topics:
            by_channel[cid].append((lt, data))
    out = {}
    for cid, items in by_channel.items():
        topic, schema = channels[cid]
        items.sort(key=lambda it: it[0])
        frame = _decode(f"{path}: {topic}", schema, [it[1] for it in items])
        if "t" not in frame.columns:
            frame.insert(0, "t", np.array([it[0] for it in items], dtype=np.int64) / 1e9)
        out[topic] = frame
    for cid, (topic, _) in channels.items():
        if topic not in out and (topics is None or topic in topics):
            out[topic] = pd.DataFrame({"t": pd.Series(dtype=float)})
    return out, metadata


def _nullable_floats(col: pd.Series) -> pd.Series:
    """JSON null in a numeric column reads as NaN (a column of numbers and None is object)."""
    if col.dtype == object:
        vals = col.dropna()
        if len(vals) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            return col.astype(float)
    return col


def read_signals(path: str | Path, *, recover: bool = False) -> pd.DataFrame:
    """The logged samples as one wide frame with columns ``closedloop.SIGNALS``, then an external
    controller's own signals if the file has them (the MLP learner's ``mlp_*``): the same frame
    as ``SimResult.frame()`` for the logged rows.  The topic layout and the signal list are the
    ones the file records (its "wmr_exp.mcap" metadata), so files of other versions read back
    too.  A recovered file of a killed run has no controller signals (they are written last)."""
    frames, metadata = _read(path, None, recover, signal_topics_only=True)
    layout, signals = _layout(metadata)
    missing = [n for n in layout if n not in frames]
    if missing:
        raise McapReadError(f"{path}: no signal topics {missing}")
    n = min(len(frames[n]) for n in layout)  # equal in any file; a cut chunk is dropped whole
    if n == 0:  # a file cut before its first chunk
        return pd.DataFrame({s: pd.Series(dtype=float) for s in signals})
    cols = {}
    for topic in layout:
        # message fields are the signal names (JSON files) or their lower-case forms (CDR)
        fr = frames[topic].iloc[:n].rename(columns={msg_field(f): f for f in layout[topic]})
        for c in fr.columns:
            if c == "t" and "t" in cols:
                if not np.array_equal(cols["t"], fr["t"].to_numpy(float)):
                    raise McapReadError(f"{path}: {topic} is not sampled at the same times as the others")
                continue
            cols.setdefault(c, fr[c].to_numpy())
    absent = [s for s in signals if s not in cols]
    if absent:
        raise McapReadError(f"{path}: signals {absent} are in no topic")
    out = {s: np.asarray(cols[s], dtype=float) for s in signals}
    for topic, fields in _extra_topics(metadata).items():
        fr = frames.get(topic)
        if fr is None or len(fr) < n:  # cut before its chunks were written (recover=True)
            continue
        fr = fr.iloc[:n]
        if not np.array_equal(out["t"], fr["t"].to_numpy(float)):
            raise McapReadError(f"{path}: {topic} is not sampled at the same times as the signals")
        out.update((f, fr[msg_field(f)].to_numpy(float)) for f in fields if f not in out)
    return pd.DataFrame(out)


def read_metadata(path: str | Path, *, recover: bool = False) -> dict[str, dict]:
    """Metadata records by name.  A record's "json" value is decoded and returned as the record
    (``read_metadata(p)["config"]`` is the resolved config, ``["summary"]`` the run summary);
    other records are returned as their string maps."""
    _, _, metadata = _scan(path, recover)
    out = {}
    for name, data in metadata:
        out[name] = json.loads(data["json"]) if "json" in data else data
    return out
