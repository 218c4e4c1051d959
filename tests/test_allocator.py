"""`keep_freed_memory`: freed blocks are reused instead of being faulted in again."""
from __future__ import annotations

import json
import os
import subprocess
import sys

# Ten 10 MB blocks, three times over, as a forward pass allocates and frees its activations:
# how many pages the third round has to fault in (a kernel page fault per fresh 4 kB page).
_PROBE = """
import json, resource, sys
import numpy as np
from chadet_core.allocator import keep_freed_memory
applied = keep_freed_memory()
def round_of_blocks():
    blocks = [np.ones(10 * 2**20, np.uint8) for _ in range(10)]
    del blocks
for _ in range(2):
    round_of_blocks()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
round_of_blocks()
print(json.dumps({"applied": applied, "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before}))
"""


def _probe(setting: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "CHADET_MALLOC" and not k.startswith("MALLOC_")}
    if setting is not None:
        env["CHADET_MALLOC"] = setting
    done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, env=env, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    default, tuned = _probe("default"), _probe(None)
    assert not default["applied"] and tuned["applied"]
    pages = 100 * 2**20 // 4096
    assert tuned["faults"] < pages // 20, tuned
    # glibc's defaults give part of the heap back at each free and fault it in again.
    assert default["faults"] > tuned["faults"] + pages // 10, (default, tuned)
