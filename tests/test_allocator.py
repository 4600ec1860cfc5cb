"""eliot_lo.allocator: glibc keeps freed buffers for reuse once the thresholds are fixed."""

import platform
import subprocess
import sys

import pytest

from eliot_lo import allocator

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

# In a fresh interpreter: glibc's thresholds adapted to one 5.6 MB buffer, then three 4 MB
# buffers at a time allocated and freed 50 times. With the adaptive thresholds the free
# memory at the top of the heap (12 MB) exceeds the trim threshold (11.2 MB) and goes back
# to the OS every time, so every page faults in again; with the fixed ones it stays.
PATTERN = r"""
import resource, sys
import numpy as np
if sys.argv[1] == "1":
    from eliot_lo.allocator import keep_freed_memory
    assert keep_freed_memory()
a = np.ones(700_000); del a
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(50):
    xs = [np.ones(500_000) for _ in range(3)]
    del xs
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(keep: bool) -> int:
    out = subprocess.run([sys.executable, "-c", PATTERN, "1" if keep else "0"], check=True, capture_output=True,
                         text=True)  # fmt: skip
    return int(out.stdout.strip())


@pytest.mark.skipif(not GLIBC, reason="the thresholds are glibc's")
def test_freed_buffers_are_reused_instead_of_faulted_in_again():
    adaptive, fixed = _faults(False), _faults(True)
    assert adaptive > 50 * 3 * 4_000_000 / 4096 / 2  # about every page of every buffer, every time
    assert fixed < adaptive / 20


def test_the_environment_and_other_c_libraries_are_left_alone(monkeypatch):
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1000000")
    assert allocator._set() is False
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_")
    monkeypatch.setattr(platform, "libc_ver", lambda: ("", ""))
    assert allocator._set() is False


def test_the_learned_estimators_set_it_by_default(monkeypatch):
    from eliot_lo.odometry import learned

    calls = []
    monkeypatch.setattr(learned, "keep_freed_memory", lambda: calls.append(1) or True)
    weights = learned.shipped_weights()
    net = learned.EliotPredictor(learned.EliotConfig(weights=weights))
    assert calls == [1] and net.config()["keep_freed_memory_resolved"] is True
    net = learned.EliotPredictor(learned.EliotConfig(weights=weights, keep_freed_memory=False))
    assert calls == [1] and net.config()["keep_freed_memory_resolved"] is False
