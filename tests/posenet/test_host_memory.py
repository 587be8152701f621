"""posenet.cpu.host_memory: freed host memory is kept and reused instead of being page-faulted in again."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap

import pytest

from posenet.cpu import host_memory

# In a fresh interpreter (the setting is process-wide), in a worker thread as XLA's buffers are: malloc,
# touch and free a 48 MB block 8 times and count the page faults of the last 7 rounds. glibc's default
# serves such a block from a new mmap every time (or from the thread's own arena, which hands freed
# memory back), so all its pages fault again; with keep_freed_memory the heap keeps it. (Raw malloc:
# NumPy asks for huge pages, which hides the faults' count, not their cost.)
_PROBE = textwrap.dedent("""
    import ctypes, json, resource, sys, threading
    from posenet.cpu import host_memory
    libc = ctypes.CDLL(None)
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    applied = host_memory.keep_freed_memory() if sys.argv[1] == "keep" else None
    size = 48 * 2**20
    counts = []
    def rounds():
        for i in range(8):
            counts.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)
            block = libc.malloc(size)
            ctypes.memset(block, 1, size)
            libc.free(block)
        counts.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)
    worker = threading.Thread(target=rounds)
    worker.start()
    worker.join()
    print(json.dumps({"applied": applied, "faults_per_round": (counts[-1] - counts[1]) / 7}))
""")
_PAGES = 48 * 2**20 // 4096


def _probe(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(host_memory._glibc() is None, reason="glibc malloc only (this is what CI runs on)")
def test_freed_buffers_are_reused_without_page_faults():
    default, kept = _probe("default"), _probe("keep")
    assert default["faults_per_round"] > 0.9 * _PAGES  # the baseline really faults every page again
    assert kept["applied"] is True
    assert kept["faults_per_round"] < 0.01 * _PAGES


def test_without_glibc_nothing_is_changed_and_a_warning_says_so(monkeypatch, caplog):
    monkeypatch.setattr(host_memory, "_glibc", lambda: None)
    with caplog.at_level(logging.WARNING):
        assert host_memory.keep_freed_memory() is False
    assert "not glibc" in caplog.text


def test_a_refused_setting_is_reported(monkeypatch, caplog):
    class RefusingLibc:
        def mallopt(self, param, value):
            return 0 if param == host_memory.M_ARENA_MAX else 1

    monkeypatch.setattr(host_memory, "_glibc", RefusingLibc)
    with caplog.at_level(logging.WARNING):
        assert host_memory.keep_freed_memory() is False
    assert str(host_memory.M_ARENA_MAX) in caplog.text
