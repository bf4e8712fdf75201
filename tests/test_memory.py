"""objectmap.memory: the allocator told to return large freed blocks (glibc's fixed mmap threshold)."""

import platform
import sys

from objectmap.memory import return_large_blocks


def test_glibc_takes_the_fixed_threshold_and_other_systems_are_left_alone(monkeypatch):
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    monkeypatch.delenv("GLIBC_TUNABLES", raising=False)
    took = return_large_blocks()
    if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
        assert took is True
    else:
        assert took is False


def test_every_command_sets_it_first(monkeypatch, capsys):
    import objectmap.memory as memory
    from objectmap.cli import main

    calls = []
    monkeypatch.setattr(memory, "return_large_blocks", lambda: calls.append(1) or True)
    assert main(["config", "show"]) == 0
    assert calls == [1]
    assert "grid" in capsys.readouterr().out


def test_a_threshold_the_environment_sets_is_left_as_the_user_set_it(monkeypatch):
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "262144")
    assert return_large_blocks() is False
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_")
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.mmap_threshold=1048576")
    assert return_large_blocks() is False
