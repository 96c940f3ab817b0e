"""signals.mcap: what a run logs, how it reads back, and what survives a killed run.

The file is written by wmr_exp.mcap_log's own MCAP writer and read here with the `mcap` package's
readers (through wmr_exp.mcap_io and directly; CDR messages decoded by `mcap_ros2`) and, when
Node is present, with `@mcap/core` and Foxglove's ROS 2 decoder.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml
import pandas as pd
import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from omegaconf import OmegaConf

from conftest import ROOT, make_cfg
from wmr_exp import closedloop as cl
from wmr_exp import mcap_io, mcap_log
from wmr_exp.app import run
from wmr_exp.engine import Scenario, simulate

JS = ROOT / "tests" / "js"
SIGNAL_TOPICS = [tp.name for tp in mcap_log.TOPICS]
PER_SAMPLE = SIGNAL_TOPICS + [mcap_log.TF_TOPIC, mcap_log.ROBOT_TOPIC, mcap_log.REFERENCE_TOPIC]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """A finished 2 s paper run, and the same run simulated in memory."""
    out = tmp_path_factory.mktemp("paper")
    cfg = make_cfg("sim.T=2", "logging.chunk=0.25")  # 8 chunks
    summary = run(cfg, out)
    return out / mcap_log.FILE_NAME, cfg, simulate(Scenario.from_config(cfg)), summary


def _messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        msgs = [(ch.topic, msg.log_time, msg.data, schema) for schema, ch, msg in reader.iter_messages()]
    return summary, msgs


def test_round_trip_equals_the_in_memory_run(paper_run):
    path, _, res, _ = paper_run
    back = mcap_io.read_signals(path)
    assert list(back.columns) == list(cl.SIGNALS)
    # exact: CDR stores each double's bits
    np.testing.assert_array_equal(back.to_numpy(), res.frame().to_numpy())
    pd.testing.assert_frame_equal(back, pd.read_parquet(path.parent / "timeseries.parquet"))


def test_topics_carry_every_signal_once_under_its_name(paper_run):
    path, _, res, _ = paper_run
    named = [f for tp in mcap_log.signal_topics() for f in tp.fields if f not in mcap_log.DERIVED]
    assert sorted(named) == sorted(set(cl.SIGNALS) - {"t"})  # each exactly once
    frames = mcap_io.read_topics(path)
    assert set(frames) == set(PER_SAMPLE) | {mcap_log.SCENE_TOPIC}
    pose = frames["/robot/pose"]
    assert list(pose.columns) == ["t", "x", "y", "theta"]
    np.testing.assert_array_equal(pose["x"], res.column("x"))
    dist = frames["/observer/disturbance"]
    np.testing.assert_allclose(dist["d_err_1"], res.column("d_hat_1") - res.column("d_1"), rtol=0, atol=0)
    tf = frames["/tf"]
    np.testing.assert_array_equal(tf["translation.x"], res.column("x"))
    th = np.arctan2(tf["rotation.z"], tf["rotation.w"]) * 2
    np.testing.assert_allclose(np.angle(np.exp(1j * (th - res.column("theta")))), 0, atol=1e-12)
    ref = frames["/viz/reference"]
    np.testing.assert_array_equal(ref["pose.position.y"], res.column("y_d"))


def _expected(res, field: str, tau_max: float) -> np.ndarray:
    """A signal topic's field as the writer derives it from the run's signals."""
    col = res.column
    gamma = np.stack([col(f"Gamma_{i}{j}") for i in range(3) for j in range(3)], axis=1)
    derived = {"d_err_1": lambda: col("d_hat_1") - col("d_1"), "d_err_2": lambda: col("d_hat_2") - col("d_2"),
               "Gamma_norm": lambda: np.sqrt((gamma ** 2).sum(axis=1)),
               "saturated_1": lambda: np.abs(col("tau_applied_1")) >= tau_max,
               "saturated_2": lambda: np.abs(col("tau_applied_2")) >= tau_max}
    return derived[field]() if field in derived else col(field)


def test_a_scene_path_holds_at_most_path_points_points():
    """The stride left room for the current sample, which ends a path between stride points: a
    path held path_points + 1 points (51 of 50 at T = 0.495 s)."""
    for n in range(1, 400):
        for points in range(2, 60):
            s = mcap_log.path_stride(n, points)
            longest = max(k // s + 1 + (k % s != 0) for k in range(n))
            assert longest <= points, (n, points, s, longest)
            if s > 1:  # the smallest such stride: one less would exceed
                assert max(k // (s - 1) + 1 + (k % (s - 1) != 0) for k in range(n)) > points, (n, points, s)


def test_the_scene_of_a_run_keeps_its_paths_within_path_points(tmp_path):
    from wmr_exp.app import run

    run(make_cfg("sim.T=0.495", "logging.path_points=50", "logging.scene_period=0.495", "logging.timeseries=false"),
        tmp_path)
    _, msgs = _messages(tmp_path / "signals.mcap")
    last = json.loads([d for t, _, d, _ in msgs if t == mcap_log.SCENE_TOPIC][-1])
    lengths = {e["id"]: len(e["lines"][0]["points"]) for e in last["entities"] if e["lines"]}
    assert lengths["path/robot"] == lengths["path/reference"] == 34, lengths  # 100 samples: every 3rd, and the last


def test_every_channel_has_a_schema_and_every_message_decodes(paper_run):
    path, cfg, res, _ = paper_run
    tau_max = Scenario.from_config(cfg).true_plant.tau_max
    summary, msgs = _messages(path)
    assert summary.channels and len(summary.channels) == len(PER_SAMPLE) + 1
    signal = {tp.name: tp for tp in mcap_log.signal_topics()}
    kinds = {ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id].encoding, summary.schemas[ch.schema_id].name)
             for ch in summary.channels.values()}
    for topic, tp in signal.items():
        assert kinds[topic] == ("cdr", "ros2msg", f"wmr_exp/msg/{tp.schema.split('.')[-1]}")
    assert kinds[mcap_log.TF_TOPIC] == ("cdr", "ros2msg", "foxglove_msgs/msg/FrameTransform")
    for topic in (mcap_log.ROBOT_TOPIC, mcap_log.REFERENCE_TOPIC):
        assert kinds[topic] == ("cdr", "ros2msg", "foxglove_msgs/msg/PoseInFrame")
    assert kinds[mcap_log.SCENE_TOPIC] == ("json", "jsonschema", "foxglove.SceneUpdate")
    scene = [json.loads(d) for t, _, d, _ in msgs if t == mcap_log.SCENE_TOPIC]
    validator = Draft202012Validator(json.loads(next(s for t, _, _, s in msgs if t == mcap_log.SCENE_TOPIC).data))
    for m in scene:
        validator.validate(m)  # raises on the first invalid message
    # the CDR messages, decoded by the mcap package's ROS 2 decoder, hold the signals bit for bit
    with open(path, "rb") as f:
        decoded: dict[str, list] = {}
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, _, msg in reader.iter_decoded_messages(topics=[*signal, *PER_SAMPLE[-3:]]):
            decoded.setdefault(ch.topic, []).append(msg)
    for topic, tp in signal.items():
        got = decoded[topic]
        np.testing.assert_array_equal([m.t for m in got], res.column("t"))
        for f in tp.fields:
            np.testing.assert_array_equal([getattr(m, mcap_log.msg_field(f)) for m in got], _expected(res, f, tau_max), err_msg=f)
    ns = np.rint(res.column("t") * 1e9).astype(np.int64)
    tf = decoded[mcap_log.TF_TOPIC]
    assert {(m.parent_frame_id, m.child_frame_id) for m in tf} == {("world", "robot")}
    np.testing.assert_array_equal([m.timestamp.sec * 10**9 + m.timestamp.nanosec for m in tf], ns)
    np.testing.assert_array_equal([m.translation.x for m in tf], res.column("x"))
    np.testing.assert_array_equal([m.rotation.w for m in tf], np.cos(res.column("theta") / 2))
    ref = decoded[mcap_log.REFERENCE_TOPIC]
    np.testing.assert_array_equal([m.pose.position.y for m in ref], res.column("y_d"))
    np.testing.assert_array_equal([m.pose.orientation.z for m in ref], np.sin(res.column("theta_d") / 2))
    assert {m.frame_id for m in ref} == {"world"}


def test_every_field_of_every_signal_topic_is_described():
    """The schemas describe themselves: each field's comment says what it is (and its unit),
    not only its name, also for the MLP learner's own topic."""
    from wmr_exp.mlp import RobotMLP

    topics = [*mcap_log.signal_topics(), mcap_log.learner_topic(RobotMLP.COLUMNS)]
    for tp in topics:
        for f in tp.fields:
            text = mcap_log.DESCRIPTIONS.get(f, "")
            assert text and text != f, f"{tp.name}: field {f} has no description"
        schema = mcap_log._signal_msg(tp)  # the channel's ROS 2 message definition
        assert all(f"{mcap_log.msg_field(f)}  # {mcap_log.DESCRIPTIONS[f]}" in schema for f in tp.fields)


def test_message_count_is_samples_times_topics_and_time_is_monotone(paper_run):
    path, cfg, res, summary = paper_run
    n = res.signals.shape[0]
    assert n == 401
    smry, msgs = _messages(path)
    scene = n // round(cfg.logging.scene_period / cfg.sim.dt) + 1  # t = 0, 0.5, ..., 2
    assert smry.statistics.message_count == len(msgs) == n * len(PER_SAMPLE) + scene
    assert summary["signals_mcap"]["messages"] == len(msgs)
    ns = np.rint(res.column("t") * 1e9).astype(np.int64)
    for topic in PER_SAMPLE:
        lt = np.array([m[1] for m in msgs if m[0] == topic])
        np.testing.assert_array_equal(lt, ns)  # nanoseconds of simulation time, one per sample
    with open(path, "rb") as f:  # sequence numbers count each channel's messages from 0
        seqs: dict[str, list[int]] = {}
        for _, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            seqs.setdefault(ch.topic, []).append(msg.sequence)
    assert all(v == list(range(len(v))) for v in seqs.values())
    # in file order (what a streaming reader sees) time never goes back
    stream = [r.log_time for r in StreamReader(str(path)).records if type(r).__name__ == "Message"]
    assert len(stream) == len(msgs) and np.all(np.diff(stream) >= 0)
    assert smry.statistics.message_start_time == 0 and smry.statistics.message_end_time == ns[-1]


def test_metadata_holds_the_config_and_the_summary(paper_run):
    path, cfg, _, summary = paper_run
    meta = mcap_io.read_metadata(path)
    assert meta["config"] == OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    raw = dict(mcap_io._scan(path, False)[2])  # the human-readable copy says the same
    assert yaml.safe_load(raw["config"]["yaml"]) == meta["config"]
    on_disk = json.loads((path.parent / "summary.json").read_text())
    assert meta["summary"]["status"] == on_disk["status"] == "ok"
    assert meta["summary"]["Wc"] == on_disk["Wc"] and meta["summary"]["seed"] == 0
    assert meta["wmr_exp.mcap"]["signals"] == json.dumps(list(cl.SIGNALS))


def test_decimation_logs_every_nth_sample(tmp_path):
    cfg = make_cfg("sim.T=1", "logging.decimation=3", "logging.timeseries=false")
    run(cfg, tmp_path)
    back = mcap_io.read_signals(tmp_path / mcap_log.FILE_NAME)
    full = simulate(Scenario.from_config(cfg)).frame()
    np.testing.assert_array_equal(back.to_numpy(), full.iloc[::3].to_numpy())


def test_mcap_off_writes_no_file(tmp_path):
    summary = run(make_cfg("sim.T=0.5", "logging.mcap=false"), tmp_path)
    assert summary["status"] == "ok" and not (tmp_path / mcap_log.FILE_NAME).exists()
    assert "signals_mcap" not in summary


def test_saturation_flags(tmp_path):
    run(make_cfg("sim.T=1", "plant.tau_max=0.2"), tmp_path)
    tq = mcap_io.read_topics(tmp_path / mcap_log.FILE_NAME, topics=["/control/torque"])["/control/torque"]
    for j in (1, 2):
        at_limit = np.abs(tq[f"tau_applied_{j}"]) >= 0.2
        assert tq[f"saturated_{j}"].dtype == bool and (tq[f"saturated_{j}"] == at_limit).all()
    assert tq["saturated_1"].any() and not tq["saturated_1"].all()


def test_non_finite_values_are_kept_bit_for_bit_and_counted(tmp_path):
    res = simulate(Scenario.from_config(make_cfg("sim.T=0.2")))
    rows = res.signals.copy()
    rows[5, cl.SIGNALS.index("delta")] = np.nan
    rows[7, cl.SIGNALS.index("V1")] = -np.inf
    path = tmp_path / "s.mcap"
    log = mcap_log.SignalLog(path, dt=0.005, n_samples=rows.shape[0])
    log.write(rows)
    assert log.close()["non_finite"] == 2
    frames = mcap_io.read_topics(path, topics=["/learner/critic", "/kinematics/lyapunov"])
    assert np.isnan(frames["/learner/critic"]["delta"][5]) and np.isfinite(frames["/learner/critic"]["delta"][4])
    assert frames["/kinematics/lyapunov"]["v1"][7] == -np.inf
    back = mcap_io.read_signals(path)
    np.testing.assert_array_equal(back.to_numpy(), rows)


def test_background_and_inline_writing_give_the_same_bytes(tmp_path):
    res = simulate(Scenario.from_config(make_cfg("sim.T=3")))
    files = []
    for bg in (True, False):
        path = tmp_path / f"bg{bg}.mcap"
        log = mcap_log.SignalLog(path, dt=0.005, n_samples=res.signals.shape[0], background=bg)
        for i in range(0, res.signals.shape[0], 150):
            log.write(res.signals[i:i + 150])
        log.close({"status": "ok"})
        files.append(path.read_bytes())
    assert files[0] == files[1]


def test_truncated_file_recovers_complete_chunks_and_corruption_raises(paper_run, tmp_path):
    path, _, res, _ = paper_run
    data = path.read_bytes()
    ref = res.frame().to_numpy()
    seen = set()
    for frac in (0.05, 0.3, 0.55, 0.8, 0.97):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[:int(len(data) * frac)])
        with pytest.raises(mcap_io.McapReadError, match="recover=True"):
            mcap_io.read_signals(cut)
        back = mcap_io.read_signals(cut, recover=True)
        assert len(back) <= len(ref) and list(back.columns) == list(cl.SIGNALS)
        np.testing.assert_array_equal(back.to_numpy(), ref[:len(back)])  # a prefix, exactly
        if len(back):  # the config is written before the first chunk
            assert mcap_io.read_metadata(cut, recover=True)["config"]["sim"]["T"] == 2.0
        seen.add(len(back))
    assert 0 in seen and len(seen) >= 4
    # a killed writer leaves whole records (a chunk and its indexes are written at once): cut at
    # every record boundary, the file says it is unfinished, also where the byte at the
    # footer's place happens to read as the footer's opcode (it did after message indexes)
    starts = sorted(o for offsets in _record_offsets(data).values() for o in offsets)
    for a, e in zip(starts, starts[1:-3]):  # each record of the data section, cut after it
        whole = bytearray(data[:e])
        if e - a > 9 + 37:  # and with the byte at the footer's place reading as its opcode
            whole[e - 37] = mcap_log.OP_FOOTER
        (tmp_path / "whole.mcap").write_bytes(bytes(whole))
        with pytest.raises(mcap_io.McapReadError, match=r"was not finished .*; recover=True \(read_signals, read_topics"):
            mcap_io.read_signals(tmp_path / "whole.mcap")
    # a flipped byte inside the first chunk: its CRC fails, in both modes
    first_chunk = _record_offsets(data)[mcap_log.OP_CHUNK][0]
    bad = bytearray(data)
    bad[first_chunk + 200] ^= 0xFF
    (tmp_path / "bad.mcap").write_bytes(bytes(bad))
    for recover in (False, True):
        with pytest.raises(mcap_io.McapReadError):
            mcap_io.read_signals(tmp_path / "bad.mcap", recover=recover)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(mcap_io.McapReadError, match="magic|unreadable"):
        mcap_io.read_topics(tmp_path / "junk.mcap", recover=True)
    with pytest.raises(mcap_io.McapReadError, match="no such file"):
        mcap_io.read_topics(tmp_path / "missing.mcap")


def _record_offsets(data: bytes) -> dict[int, list[int]]:
    """Offsets of the top-level records by opcode (walking opcode + length)."""
    import struct

    out: dict[int, list[int]] = {}
    pos = 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > len(data):
            break
        out.setdefault(op, []).append(pos)
        pos += 9 + length
    return out


def test_failed_run_still_finishes_the_file(tmp_path, monkeypatch):
    import wmr_exp.engine as engine

    real = engine.simulate

    def failing(sc, *, chunk=1.0, on_chunk=None, fixed_h=0.0):
        def hook(rows):
            on_chunk(rows)
            if rows[-1, 0] >= 1.0:
                raise RuntimeError("boom")
        return real(sc, chunk=chunk, on_chunk=hook, fixed_h=fixed_h)

    monkeypatch.setattr(engine, "simulate", failing)
    with pytest.raises(RuntimeError, match="boom"):
        run(make_cfg("sim.T=3", "logging.chunk=0.5"), tmp_path)
    path = tmp_path / mcap_log.FILE_NAME
    back = mcap_io.read_signals(path)  # a full indexed read: summary and indexes are there
    assert len(back) == 201 and back["t"].iloc[-1] == 1.0
    meta = mcap_io.read_metadata(path)
    assert meta["summary"]["status"] == "failed" and "boom" in meta["summary"]["reason"]


@pytest.mark.parametrize("mcap", ["true", "false"])
def test_non_finite_signals_mark_the_run_diverged_with_or_without_the_log(tmp_path, monkeypatch, mcap):
    """A signal that is not finite while the state is (the engine says ok) makes the run
    diverged, whether signals.mcap is written or not."""
    import wmr_exp.engine as engine

    real = engine.simulate

    def poisoned(sc, **kw):
        res = real(sc, **kw)
        res.signals[3, cl.S_V1] = np.nan
        return res

    monkeypatch.setattr(engine, "simulate", poisoned)
    summary = run(make_cfg("sim.T=0.5", f"logging.mcap={mcap}"), tmp_path)
    assert summary["status"] == "diverged"
    assert summary["reason"] == "non-finite signal values (1 of them)"
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "diverged"
    if mcap == "true":
        assert mcap_io.read_metadata(tmp_path / mcap_log.FILE_NAME)["summary"]["status"] == "diverged"


def test_a_writing_error_fails_the_run_and_its_directory_says_so(tmp_path, monkeypatch):
    """signals.mcap is written while the run goes on; an error of its writer (here at the last
    block, which is still being written while the tables are made) fails the run."""
    real = mcap_log.SignalLog._write_block

    def failing(self, rows):
        if rows[-1, 0] >= 1.0:
            raise OSError("disk full")
        real(self, rows)

    monkeypatch.setattr(mcap_log.SignalLog, "_write_block", failing)
    with pytest.raises(OSError, match="disk full"):
        run(make_cfg("sim.T=1", "logging.chunk=0.5"), tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed" and "disk full" in summary["reason"]
    assert len(mcap_io.read_signals(tmp_path / mcap_log.FILE_NAME, recover=True)) == 101  # the first block


def test_killed_run_leaves_a_stream_readable_file(tmp_path):
    """SIGKILL mid-run: a streaming read recovers every chunk but the last unflushed one."""
    out = tmp_path / "run"
    path = out / mcap_log.FILE_NAME
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    p = subprocess.Popen([sys.executable, "-m", "wmr_exp", "sim.T=1000", "logging.timeseries=false",
                          f"hydra.run.dir={out}"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and p.poll() is None:
            if path.exists() and len(_record_offsets(path.read_bytes()).get(mcap_log.OP_CHUNK, [])) >= 5:
                break
            time.sleep(0.02)
        assert p.poll() is None, f"the run ended before it was killed: {p.stderr.read().decode()[-2000:]}"
        p.send_signal(signal.SIGKILL)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    data = path.read_bytes()
    with pytest.raises(mcap_io.McapReadError):
        mcap_io.read_signals(path)  # not finished: no summary
    back = mcap_io.read_signals(path, recover=True)
    chunks = _record_offsets(data)[mcap_log.OP_CHUNK]
    n_chunks = len(chunks)
    per = round(make_cfg().logging.chunk / make_cfg().sim.dt)  # samples per chunk
    assert n_chunks >= 5 and len(back) == per + 1 + per * (n_chunks - 1)  # every complete chunk
    # what is lost is at most a partly written last chunk
    tail = len(data) - mcap_io.complete_prefix(data)
    assert tail < 2 * max(b - a for a, b in zip(chunks, chunks[1:]))
    t_end = float(back["t"].iloc[-1])
    ref = simulate(Scenario.from_config(make_cfg(f"sim.T={t_end + 1.0}"))).frame()
    np.testing.assert_array_equal(back.to_numpy(), ref.iloc[:len(back)].to_numpy())
    assert mcap_io.read_metadata(path, recover=True)["config"]["sim"]["T"] == 1000.0


def _node_check(path: Path) -> dict:
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node/npm not on PATH: the @mcap/core reader check needs Node.js")
    if not (JS / "node_modules" / "@mcap" / "core").is_dir():
        inst = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=JS, capture_output=True, text=True,
                              timeout=600)
        if inst.returncode != 0:
            pytest.skip(f"npm ci in tests/js failed (no registry?): {inst.stderr.strip()[-300:]}")
    p = subprocess.run([node, "check_mcap.mjs", str(path)], cwd=JS, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def test_mcap_core_reads_every_message_with_crc_validation(paper_run):
    path, cfg, res, _ = paper_run
    tau_max = Scenario.from_config(cfg).true_plant.tau_max
    js = _node_check(path)
    summary, msgs = _messages(path)
    n = res.signals.shape[0]
    assert js["messages"] == js["statistics_messages"] == len(msgs)
    assert js["stream"]["done"] and js["stream"]["messages"] == len(msgs)
    assert js["data_crc_ok"] is True and js["chunks"] == len(summary.chunk_indexes)
    for topic in PER_SAMPLE:
        assert js["topics"][topic] == {"count": n, "monotone": True, "decode_errors": 0}
        assert js["stream"]["topics"][topic] == js["topics"][topic]
    assert js["topics"][mcap_log.SCENE_TOPIC]["decode_errors"] == 0
    signal = {tp.name: tp for tp in mcap_log.signal_topics()}
    for topic, ch in js["channels"].items():
        kind = ("json", "jsonschema") if topic == mcap_log.SCENE_TOPIC else ("cdr", "ros2msg")
        assert (ch["message_encoding"], ch["schema_encoding"]) == kind and ch["schema_parses"]
        # the foxglove_msgs definitions are the ones Foxglove's schema generator makes
        assert ch["official_ros2"] is (True if topic in PER_SAMPLE[-3:] else None)
    # Foxglove's ROS 2 decoder reads the CDR messages to the same values (shortest round-trip JSON)
    assert set(js["decoded"]) == set(PER_SAMPLE)
    tf, robot = js["decoded"][mcap_log.TF_TOPIC], js["decoded"][mcap_log.ROBOT_TOPIC]
    np.testing.assert_array_equal(tf["translation.y"], res.column("y"))
    np.testing.assert_array_equal(robot["pose.orientation.z"], np.sin(res.column("theta") / 2))
    np.testing.assert_array_equal(np.array(tf["timestamp.sec"]) * 10**9 + np.array(tf["timestamp.nanosec"]),
                                  np.rint(res.column("t") * 1e9).astype(np.int64))
    assert set(tf["child_frame_id"]) == {"robot"} and set(robot["frame_id"]) == {"world"}
    for topic, tp in signal.items():
        got = js["decoded"][topic]
        assert list(got) == ["t", *map(mcap_log.msg_field, tp.fields)]
        np.testing.assert_array_equal(got["t"], res.column("t"))
        for f in tp.fields:
            np.testing.assert_array_equal(got[mcap_log.msg_field(f)], _expected(res, f, tau_max), err_msg=f)
    assert {"config", "summary"} <= set(js["metadata"])
    # the scene updates are valid against Foxglove's own published JSON schema
    official = {k: Draft202012Validator(v) for k, v in js["official_schemas"].items()}
    checked = set()
    for topic, _, data, schema in msgs:
        if schema.name in official:
            official[schema.name].validate(json.loads(data))
            checked.add(schema.name)
    assert checked == set(official)


def test_precomputed_runs_write_the_same_signals_file(paper_run, tmp_path):
    """The batch launcher hands run() a finished simulation: the file has the same chunks and
    messages as the one written live (only the summary record differs: wall times)."""
    path, cfg, res, _ = paper_run
    run(cfg, tmp_path, precomputed=(Scenario.from_config(cfg), res))
    other = tmp_path / mcap_log.FILE_NAME
    live, late = path.read_bytes(), other.read_bytes()
    summary_at = _record_offsets(live)[mcap_log.OP_METADATA][-1]  # the summary record
    assert live[:summary_at] == late[:_record_offsets(late)[mcap_log.OP_METADATA][-1]]
    pd.testing.assert_frame_equal(mcap_io.read_signals(other), mcap_io.read_signals(path))


@pytest.mark.parametrize("override, key", [("logging.decimation=0", "logging.decimation"),
                                           ("logging.chunk=0", "logging.chunk"),
                                           ("logging.path_points=1", "logging.path_points"),
                                           ("logging.zstd_level=40", "logging.zstd_level")])
def test_bad_logging_settings_fail_naming_the_key(override, key, tmp_path):
    with pytest.raises(ValueError, match=key):
        run(make_cfg("sim.T=0.1", override), tmp_path / "run")
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_format_version_1_files_with_json_signal_topics_read_back():
    """tests/data/signals_v1.mcap: a 0.1 s run (a NaN at sample 3) written by the format-1
    writer, whose signal topics were JSON under the signal names."""
    path = ROOT / "tests" / "data" / "signals_v1.mcap"
    meta = mcap_io.read_metadata(path)
    assert meta["wmr_exp.mcap"]["format_version"] == "1"
    back = mcap_io.read_signals(path)
    assert list(back.columns) == json.loads(meta["wmr_exp.mcap"]["signals"]) and len(back) == 21
    _, msgs = _messages(path)
    layout = json.loads(meta["wmr_exp.mcap"]["topics"])
    for topic, fields in layout.items():
        recs = [json.loads(d) for t, _, d, _ in msgs if t == topic]
        for f in fields:
            if f in back.columns:
                want = np.array([np.nan if r[f] is None else r[f] for r in recs], dtype=float)
                np.testing.assert_array_equal(back[f].to_numpy(), want, err_msg=f)
    assert np.isnan(back.iloc[3, 5]) and np.isfinite(back.iloc[2, 5])


@pytest.mark.parametrize("decimation", [1, 3])
def test_mlp_learner_signals_are_in_the_file(tmp_path, decimation):
    """The MLP learner's own signals (mlp_*, SimResult.extra) go into /learner/mlp once the run
    ends: read_signals gives the very frame of timeseries.parquet (decimated alike), and the
    mcap and mcap_ros2 packages read the topic."""
    cfg = make_cfg("controller=mlp_actor_critic", "sim.T=0.5", f"logging.decimation={decimation}")
    summary = run(cfg, tmp_path)
    path = tmp_path / mcap_log.FILE_NAME
    back = mcap_io.read_signals(path)
    pq = pd.read_parquet(tmp_path / "timeseries.parquet").iloc[::decimation].reset_index(drop=True)
    assert list(back.columns) == list(pq.columns) and "mlp_V_err" in back.columns
    for c in pq.columns:
        assert np.array_equal(back[c].to_numpy(), pq[c].to_numpy(), equal_nan=True), c
    fields = json.loads(mcap_io.read_metadata(path)["wmr_exp.mcap.columns"]["fields"])
    assert [c for c in pq.columns if c.startswith("mlp_")] == fields
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        stats = reader.get_summary().statistics
        msgs = list(reader.iter_decoded_messages(topics=["/learner/mlp"]))
    assert len(msgs) == len(pq) and stats.message_count == summary["signals_mcap"]["messages"]
    last = msgs[-1][3]
    assert last.t == pq["t"].iloc[-1] and last.mlp_norm_critic == pq["mlp_norm_critic"].iloc[-1]
    # a compiled controller has no such topic
    run(make_cfg("controller=pd", "sim.T=0.5"), tmp_path / "pd")
    assert "/learner/mlp" not in mcap_io.read_topics(tmp_path / "pd" / mcap_log.FILE_NAME)
