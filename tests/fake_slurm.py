"""A stand-in for SLURM's ``sbatch``, ``srun``, ``sacct`` and ``scancel`` on this machine, enough for
submitit's SLURM executor (``hydra/launcher=submitit_slurm``) to run a sweep end to end: the
array job's script that submitit writes is run as SLURM would run it, one task after another in
the background, with the environment SLURM gives a task (``SLURM_ARRAY_JOB_ID``, ``SLURM_ARRAY_TASK_ID``,
...), its ``#SBATCH`` lines kept for the test to read, and ``sacct`` reporting each task's state.

    bin_dir = install(tmp_path / "slurm")     # then PATH=bin_dir:$PATH for the launching process

Only what submitit uses is understood: ``sbatch SCRIPT`` (an ``--array=A-B%P`` job or a single
job), ``srun --unbuffered --output F [--error F] CMD...``, ``sacct ... -j ID ...``.
"""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

_HEAD = f"#!{sys.executable}\nimport os, re, subprocess, sys, time\nfrom pathlib import Path\n" \
        "STATE = Path(os.environ['FAKE_SLURM_STATE'])\n"

SBATCH = _HEAD + r'''
script = Path(sys.argv[-1])
text = script.read_text()
ids = sorted(int(p.stem) for p in STATE.glob("*.sbatch"))
job = (ids[-1] + 1) if ids else 1000
(STATE / f"{job}.sbatch").write_text(text)
m = re.search(r"^#SBATCH --array=(\d+)-(\d+)", text, re.M)
tasks = list(range(int(m.group(1)), int(m.group(2)) + 1)) if m else [None]
for t in tasks:
    (STATE / f"{job}_{t}.state" if t is not None else STATE / f"{job}.state").write_text("PENDING")
# the tasks run after sbatch returns (submitit names each task's input from the printed id)
runner = ("import os, subprocess, sys\n"
          "from pathlib import Path\n"
          "state, job, script = Path(sys.argv[1]), sys.argv[2], sys.argv[3]\n"
          "for t in sys.argv[4:]:\n"
          "    name = f'{job}_{t}' if t != 'none' else job\n"
          "    env = {**os.environ, 'SLURM_JOB_ID': name.replace('_', '0'), 'SLURM_NTASKS': '1',\n"
          "           'SLURM_JOB_NUM_NODES': '1', 'SLURM_NODEID': '0', 'SLURM_JOB_NODELIST': 'localhost',\n"
          "           'SLURM_PROCID': '0', 'SLURM_LOCALID': '0'}\n"
          "    if t != 'none':\n"
          "        env.update(SLURM_ARRAY_JOB_ID=job, SLURM_ARRAY_TASK_ID=t)\n"
          "    (state / f'{name}.state').write_text('RUNNING')\n"
          "    with open(state / f'{name}.sbatch.out', 'ab') as out:\n"
          "        rc = subprocess.run(['bash', script], env=env, stdout=out, stderr=subprocess.STDOUT).returncode\n"
          "    (state / f'{name}.state').write_text('COMPLETED' if rc == 0 else 'FAILED')\n")
subprocess.Popen([sys.executable, "-c", runner, str(STATE), str(job), str(STATE / f"{job}.sbatch"),
                  *("none" if t is None else str(t) for t in tasks)],
                 stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                 start_new_session=True)
print(f"Submitted batch job {job}")
'''

SRUN = _HEAD + r'''
args = sys.argv[1:]
out = err = None
while args and args[0].startswith("--"):
    flag = args.pop(0)
    if flag in ("--output", "--error"):
        value = args.pop(0)
        for k, v in (("%A", os.environ.get("SLURM_ARRAY_JOB_ID", "")), ("%a", os.environ.get("SLURM_ARRAY_TASK_ID", "")),
                     ("%j", os.environ["SLURM_JOB_ID"]), ("%t", "0")):
            value = value.replace(k, v)
        if flag == "--output":
            out = value
        else:
            err = value
for p in (out, err):
    if p:
        Path(p).parent.mkdir(parents=True, exist_ok=True)
fo = open(out, "ab") if out else None
fe = open(err, "ab") if err else fo
sys.exit(subprocess.run(args, stdout=fo, stderr=fe).returncode)
'''

SACCT = _HEAD + r'''
args = sys.argv[1:]
jobs = [args[i + 1] for i, a in enumerate(args) if a == "-j"]
print("JobID|State|NodeList")
for job in jobs:
    for f in sorted([*STATE.glob(f"{job}.state"), *STATE.glob(f"{job}_*.state")]):
        print(f"{f.stem}|{f.read_text()}|localhost")
'''

SCANCEL = _HEAD + "\n"  # nothing to cancel: the tasks end on their own


def install(directory: Path) -> Path:
    """Write the four commands into ``directory/bin`` (state in ``directory/state``) and return
    the bin directory; the launching process needs it first on PATH and ``FAKE_SLURM_STATE``
    (:func:`environment`)."""
    bin_dir, state = directory / "bin", directory / "state"
    bin_dir.mkdir(parents=True, exist_ok=True)
    state.mkdir(parents=True, exist_ok=True)
    for name, text in (("sbatch", SBATCH), ("srun", SRUN), ("sacct", SACCT), ("scancel", SCANCEL)):
        p = bin_dir / name
        p.write_text(text)
        p.chmod(p.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return bin_dir


def environment(directory: Path) -> dict[str, str]:
    """The environment of a launching process that uses the fake SLURM in ``directory``."""
    bin_dir = install(directory)
    return {"PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
            "FAKE_SLURM_STATE": str(directory / "state")}


def scripts(directory: Path) -> list[str]:
    """The job scripts submitted so far, in order."""
    return [p.read_text() for p in sorted((directory / "state").glob("*.sbatch"), key=lambda p: int(p.stem))]
