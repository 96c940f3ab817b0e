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
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 5
        if "not implemented" in cells[4]:  # said so in the table, never silently missing
            assert cells[1] == "n/a" and cells[3] == "n/a"
            continue
        assert cells[1].endswith("x"), row  # every benchmark produced a ratio
        assert cells[3] in ("yes", "no")
