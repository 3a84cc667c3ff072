"""workflow.memory.heap_reuse: freed memory is reused without faulting in fresh pages, and glibc's defaults return."""

import resource
import sys

import numpy as np
import pytest

from workflow import memory

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc only")


def faults_of_a_fresh_array(mb: int = 64) -> int:
    a = np.ones(mb << 17)  # mb MB of float64, freed again: the next one may reuse its pages
    del a
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    b = np.ones(mb << 17)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    del b
    return faults


def test_heap_reuse_serves_a_freed_array_again_without_page_faults():
    with memory.heap_reuse():
        inside = faults_of_a_fresh_array()
    outside = faults_of_a_fresh_array()  # mmap'd afresh and unmapped on free, as before
    assert inside < 100 < outside
