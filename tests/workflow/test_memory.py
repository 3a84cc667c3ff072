"""workflow.memory.heap_reuse: freed memory is reused without faulting in fresh pages, and glibc's defaults return."""

import subprocess
import sys

import numpy as np
import pytest

from workflow import memory

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc only")


FRESH_ARRAY_FAULTS = """
import resource, numpy as np
from workflow import memory

def faults_of_a_fresh_array(mb=64):
    a = np.ones(mb << 17)  # mb MB of float64, freed again: the next one may reuse its pages
    del a
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    b = np.ones(mb << 17)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    del b
    return faults

with memory.heap_reuse():
    inside = faults_of_a_fresh_array()
outside = faults_of_a_fresh_array()  # mmap'd afresh and unmapped on free, as before
print(inside, outside)
"""


def test_heap_reuse_serves_a_freed_array_again_without_page_faults():
    # in a fresh interpreter: in this one, earlier tests may have left a free heap hole the outside array reuses
    out = subprocess.run([sys.executable, "-c", FRESH_ARRAY_FAULTS], capture_output=True, text=True, check=True)
    inside, outside = map(int, out.stdout.split())
    # a fresh 64 MB mapping faults once per page: 16384 4 KiB pages, or 32 where numpy's MADV_HUGEPAGE gets 2 MiB ones
    assert inside < 16 < outside, (inside, outside)
