"""glibc's malloc keeps freed memory once the package is imported, unless switched off."""

import subprocess
import sys

import pytest

from benchmarl_gaingain.allocator import ENV_SWITCH, glibc

# Fills 16 blocks of 4 MiB, frees them, and prints the minor page faults of filling them again:
# kept, the freed heap is reused; left to glibc, the free heap above its trim threshold went
# back to the system and every page is faulted in anew (16 384 faults of 4 KiB pages).
FAULTS = """
import resource, torch, benchmarl_gaingain
from benchmarl_gaingain.allocator import keep_freed_memory
applied = keep_freed_memory()
def fill():
    return [torch.ones(2**20) for _ in range(16)]
blocks = fill()
del blocks
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
blocks = fill()
print(applied, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def run_faults(switch):
    env = {"PATH": "", "OMP_NUM_THREADS": "1", ENV_SWITCH: switch}
    out = subprocess.run([sys.executable, "-c", FAULTS], env=env, capture_output=True, text=True, check=True)
    applied, faults = out.stdout.split()
    return applied == "True", int(faults)


@pytest.mark.skipif(glibc() is None, reason="mallopt is glibc's")
def test_freed_blocks_are_reused_instead_of_paged_in_again():
    kept, faults_kept = run_faults("1")
    left, faults_left = run_faults("0")
    assert kept and not left
    assert faults_kept * 4 < faults_left  # measured here: 1 024-2 048 against 16 372


def test_a_bad_switch_value_is_refused():
    code = "from benchmarl_gaingain.allocator import keep_freed_memory; keep_freed_memory()"
    out = subprocess.run([sys.executable, "-c", code], env={"PATH": "", ENV_SWITCH: "yes"}, capture_output=True, text=True)
    assert out.returncode != 0 and f"{ENV_SWITCH}='yes'" in out.stderr and "expected 1" in out.stderr
