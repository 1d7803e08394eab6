"""Drop from dvc.lock the stages that dvc.yaml no longer has (DVC keeps them).

Run from the repository root after `dvc repro` when stages were renamed or removed:
`python ci/prune_lock.py`. The stage names come from `dvc stage list`, so the expansion
of foreach/matrix stages is DVC's own.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from ruamel.yaml import YAML


def main() -> int:
    listed = subprocess.run(["dvc", "stage", "list", "--name-only"], check=True,
                            capture_output=True, text=True).stdout.split()
    yaml = YAML()
    yaml.width = 4096
    path = Path("dvc.lock")
    lock = yaml.load(path.read_text())
    stale = [name for name in lock["stages"] if name not in set(listed)]
    for name in stale:
        del lock["stages"][name]
    with path.open("w") as handle:
        yaml.dump(lock, handle)
    print(f"removed {len(stale)} stale stage(s) from dvc.lock: {', '.join(stale) or '-'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
