"""Bytes a command writes to disk, checkpoints included: ``python benchmarks/checkpoint_bytes.py [ARGS]``.

Runs ``hireps ARGS --out TMP --quiet`` (default ARGS: ``viapoint``, the main job) in a subprocess and reports

* what the kernel counted as written to storage by it and its worker processes
  (``getrusage(RUSAGE_CHILDREN)`` output blocks of 512 bytes: the subprocess waits for its workers, so
  theirs are included);
* the ``.npz`` files (checkpoints, stored trials, saved optimisers) written through
  `hireps.io.write_npz_atomic`: how many, and their total size (counted by a wrapper installed before the
  worker processes fork);
* the wall time, and the size of the files left in TMP.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Runs in the subprocess: count every npz written (sizes appended to a log, one line each), then the CLI.
_CHILD = """
import os, sys
import hireps.io
from hireps.experiments import engine
from hireps import cli

log, real = sys.argv[1], hireps.io.write_npz_atomic

def counted(path, arrays):
    real(path, arrays)
    with open(log, "a") as f:
        f.write(f"{os.path.getsize(path)}\\n")

for module in (hireps.io, engine):
    module.write_npz_atomic = counted
sys.exit(cli.main(sys.argv[2:]))
"""


def main(argv: list[str]) -> None:
    args = argv or ["viapoint"]
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as tmp:  # on the disk of the project, not a tmpfs
        out, log = Path(tmp) / "run", Path(tmp) / "npz.log"
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_oublock
        start = time.perf_counter()
        cmd = [sys.executable, "-c", _CHILD, str(log), *args, "--out", str(out), "--quiet"]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        blocks = resource.getrusage(resource.RUSAGE_CHILDREN).ru_oublock - before
        sizes = [int(line) for line in log.read_text().split()] if log.exists() else []
        left = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(
        f"hireps {' '.join(args)}: {blocks * 512 / 1e6:.1f} MB written to storage; {len(sizes)} npz files "
        f"written, {sum(sizes) / 1e6:.1f} MB; {left / 1e6:.1f} MB left in --out; {wall:.0f} s"
    )


if __name__ == "__main__":
    main(sys.argv[1:])
