"""The benchmark suite runs end to end in quick mode and writes its table (no timing asserted)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import ROOT


@pytest.mark.slow
def test_benchmark_suite_quick_mode_writes_its_table(tmp_path):
    out = tmp_path / "bench.md"
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run_all.py"), "--quick", "--out", str(out)],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr
    text = out.read_text()
    assert "Machine:" in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) >= 3
    assert "the same command one control period long" in text  # the CLI row quotes its start-up floor
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 5
        if "not implemented" in cells[4]:  # said so in the table, never silently missing
            assert cells[1] == "n/a" and cells[3] == "n/a"
            continue
        assert cells[1].endswith("x"), row  # every benchmark produced a ratio
        assert cells[3] in ("yes", "no")


def test_sweep_ceiling_is_amdahls_bound(tmp_path):
    """4 jobs of 2 s each in a 10 s serial sweep: 2 s serial, so 2 workers give at most 10/(2+4)."""
    import os

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_sweep

    for j in range(4):
        d = tmp_path / str(j)
        (d / ".hydra").mkdir(parents=True)
        (d / ".hydra" / "config.yaml").write_text("")
        (d / "summary.json").write_text("{}")
        os.utime(d / ".hydra" / "config.yaml", (100.0 + 2 * j, 100.0 + 2 * j))
        os.utime(d / "summary.json", (102.0 + 2 * j, 102.0 + 2 * j))
    (tmp_path / "sweep_metrics.csv").write_text("")  # not a run directory
    serial, bound = bench_sweep.ceiling(tmp_path, 10.0, 2)
    assert serial == pytest.approx(2.0) and bound == pytest.approx(10.0 / 6.0)
    assert bench_sweep.ceiling(tmp_path, 10.0, 1)[1] == pytest.approx(1.0)


def test_sweep_ceiling_divides_the_gaps_and_keeps_the_first_jobs_imports(tmp_path):
    """A 13 s serial sweep: jobs of 3, 2, 2, 2 s with 0.5 s of Hydra's bookkeeping between
    them.  Serial: 2.5 s outside the jobs and the first job's extra 1 s (imports, which each
    worker pays); the other 8 s of spans and 1.5 s of gaps divide among the workers."""
    import os

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import bench_sweep

    for j, (a, b) in enumerate([(100.0, 103.0), (103.5, 105.5), (106.0, 108.0), (108.5, 110.5)]):
        d = tmp_path / f"{3 - j}_run"  # names in another order than the times
        (d / ".hydra").mkdir(parents=True)
        (d / ".hydra" / "config.yaml").write_text("")
        (d / "summary.json").write_text("{}")
        os.utime(d / ".hydra" / "config.yaml", (a, a))
        os.utime(d / "summary.json", (b, b))
    serial, bound = bench_sweep.ceiling(tmp_path, 13.0, 2)
    assert serial == pytest.approx(3.5) and bound == pytest.approx(13.0 / (3.5 + 9.5 / 2))
    assert bench_sweep.ceiling(tmp_path, 13.0, 1)[1] == pytest.approx(1.0)
