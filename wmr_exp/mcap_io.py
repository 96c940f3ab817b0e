"""Read a run's ``signals.mcap`` back into pandas.

    read_topics(path)    -> {topic: DataFrame}   one frame per topic: column "t" [s] and the
                                                 message fields flattened ("pose.position.x")
    read_signals(path)   -> DataFrame            one row per logged sample, columns exactly
                                                 closedloop.SIGNALS (as SimResult.frame())
    read_metadata(path)  -> {name: dict}         "config" and "summary" (decoded JSON) and the
                                                 writer's "wmr_exp.mcap" record

By default a file is read through its summary and indexes with CRC checks (a finished file).
``recover=True`` reads it as a stream instead and returns everything up to the first incomplete
record: what a run killed mid-way left behind.  Anything unreadable raises ``McapReadError``.
Reading uses the ``mcap`` package's readers, not the writer's code.
"""

from __future__ import annotations

import io
import json
import struct
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from . import closedloop as cl
from .mcap_log import MAGIC, OP_FOOTER, signal_topics


class McapReadError(Exception):
    """The file is not a readable signals.mcap (missing, corrupt, or unfinished without recover)."""


def _scan(path: str | Path, recover: bool):
    """(channels {id: topic}, messages [(channel id, log_time, data)], metadata [(name, dict)])."""
    path = Path(path)
    if not path.is_file():
        raise McapReadError(f"{path}: no such file")
    channels: dict[int, str] = {}
    messages: list[tuple[int, int, bytes]] = []
    metadata: list[tuple[str, dict]] = []
    try:
        if recover:
            _stream(path.read_bytes(), channels, messages, metadata)
        else:
            with open(path, "rb") as f:
                _indexed(f, path, channels, messages, metadata)
    except McapReadError:
        raise
    except (McapError, ValueError, KeyError, IndexError, struct.error, zstandard.ZstdError) as exc:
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


def _stream(data: bytes, channels, messages, metadata) -> None:
    def take(rec):
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message):
            messages.append((rec.channel_id, rec.log_time, rec.data))
        elif isinstance(rec, Metadata):
            metadata.append((rec.name, dict(rec.metadata)))

    end = complete_prefix(data)
    # CRCs are checked for every complete chunk (and the data section, if the file is whole)
    reader = StreamReader(io.BytesIO(data[:end]), validate_crcs=True, emit_chunks=True)
    try:
        for rec in reader.records:
            if isinstance(rec, Chunk):
                for inner in breakup_chunk(rec, validate_crc=True):
                    take(inner)
            else:
                take(rec)
    except EndOfFile:
        pass  # the cut: every complete record before it has been taken


def _indexed(f, path, channels, messages, metadata) -> None:
    reader = SeekingReader(f, validate_crcs=True)
    try:
        summary = reader.get_summary()
    except McapError as exc:
        raise McapReadError(f"{path}: no readable summary ({exc}); the file was not finished "
                            "(a killed run?): read_topics(path, recover=True) reads what is there") from exc
    if summary is None:
        raise McapReadError(f"{path}: no summary section; read it with recover=True")
    for cid, ch in summary.channels.items():
        channels[cid] = ch.topic
    for _, ch, msg in reader.iter_messages(log_time_order=False):  # read_topics sorts by time
        messages.append((ch.id, msg.log_time, msg.data))
    for m in reader.iter_metadata():
        metadata.append((m.name, dict(m.metadata)))
    stats = summary.statistics
    if stats is not None and stats.message_count != len(messages):
        raise McapReadError(f"{path}: statistics say {stats.message_count} messages, read {len(messages)}")


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def read_topics(path: str | Path, *, topics: list[str] | None = None, recover: bool = False) -> dict[str, pd.DataFrame]:
    """One DataFrame per topic (or per topic in ``topics``), rows in log-time order: column "t"
    (the message's log time in seconds, unless the message has its own "t") and every message
    field, nested fields flattened with dots; null (non-finite) values read as NaN."""
    channels, messages, _ = _scan(path, recover)
    by_topic: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    for cid, lt, data in messages:
        topic = channels.get(cid)
        if topic is None:
            raise McapReadError(f"{path}: message on unknown channel {cid}")
        if topics is None or topic in topics:
            by_topic[topic].append((lt, data))
    out = {}
    for topic, items in by_topic.items():
        items.sort(key=lambda it: it[0])
        lt = np.array([it[0] for it in items], dtype=np.int64)
        try:
            recs = json.loads(b"[" + b",".join(it[1] for it in items) + b"]")
        except ValueError as exc:
            raise McapReadError(f"{path}: {topic}: a message is not valid JSON ({exc})") from exc
        flat = [_flatten(r) for r in recs] if any(isinstance(v, dict) for v in recs[0].values()) else recs
        frame = pd.DataFrame.from_records(flat)
        if "t" not in frame.columns:
            frame.insert(0, "t", lt / 1e9)
        out[topic] = frame.apply(_nullable_floats)
    for topic in topics or ():
        if topic not in out and topic in channels.values():
            out[topic] = pd.DataFrame({"t": pd.Series(dtype=float)})
    return out


def _nullable_floats(col: pd.Series) -> pd.Series:
    """JSON null in a numeric column reads as NaN (a column of numbers and None is object)."""
    if col.dtype == object:
        vals = col.dropna()
        if len(vals) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            return col.astype(float)
    return col


def read_signals(path: str | Path, *, recover: bool = False) -> pd.DataFrame:
    """The logged samples as one wide frame with columns ``closedloop.SIGNALS`` (the same frame as
    ``SimResult.frame()`` for the logged rows)."""
    names = [tp.name for tp in signal_topics()]
    frames = read_topics(path, topics=names, recover=recover)
    missing = [n for n in names if n not in frames]
    if missing:
        raise McapReadError(f"{path}: no signal topics {missing}")
    n = min(len(frames[n]) for n in names)  # equal in any file; a cut chunk is dropped whole
    if n == 0:  # a file cut before its first chunk
        return pd.DataFrame({s: pd.Series(dtype=float) for s in cl.SIGNALS})
    cols = {}
    for topic in names:
        fr = frames[topic].iloc[:n]
        for c in fr.columns:
            if c == "t" and "t" in cols:
                if not np.array_equal(cols["t"], fr["t"].to_numpy(float)):
                    raise McapReadError(f"{path}: {topic} is not sampled at the same times as the others")
                continue
            cols.setdefault(c, fr[c].to_numpy())
    absent = [s for s in cl.SIGNALS if s not in cols]
    if absent:
        raise McapReadError(f"{path}: signals {absent} are in no topic")
    return pd.DataFrame({s: np.asarray(cols[s], dtype=float) for s in cl.SIGNALS})


def read_metadata(path: str | Path, *, recover: bool = False) -> dict[str, dict]:
    """Metadata records by name.  A record's "json" value is decoded and returned as the record
    (``read_metadata(p)["config"]`` is the resolved config, ``["summary"]`` the run summary);
    other records are returned as their string maps."""
    _, _, metadata = _scan(path, recover)
    out = {}
    for name, data in metadata:
        out[name] = json.loads(data["json"]) if "json" in data else data
    return out
