"""The compiled-kernel cache trusts only what the user built: a private directory, libraries of
the user's, not writable by others, with the hash recorded at build; anything else is rebuilt,
and a kernel that cannot be compiled or loaded runs on CasADi's VM instead of raising."""

import ctypes
import hashlib
import os
import shutil
import stat
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import requires_compiler

from estimators import Constraints, FastBackend
from estimators.synthetic import window_problems

ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


@pytest.fixture(scope="module")
def problem():
    """A small window problem (2 problems of 2 nodes: quick to compile), its guess and parameters."""
    problem, guess, p, _ = window_problems(1, 2, 2, Constraints())
    return problem, guess, p


@pytest.fixture(scope="module")
def reference(problem):
    """What CasADi's virtual machine computes for ``problem``."""
    return FastBackend(compile=False).kernel(problem[0], False).run(problem[1], problem[2], 30)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    directory = tmp_path / "cache"
    monkeypatch.setenv("COOP_AUV_CACHE", str(directory))
    return directory


@pytest.fixture
def loaded(monkeypatch):
    """``(inode, sha256)`` of every library loaded while the test runs."""
    seen, load = [], ctypes.CDLL

    def recording(path, *args, **kwargs):
        seen.append((os.stat(path).st_ino, hashlib.sha256(Path(path).read_bytes()).hexdigest()))
        return load(path, *args, **kwargs)

    monkeypatch.setattr(ctypes, "CDLL", recording)
    return seen


def kernel(problem):
    """A new backend's kernel (nothing kept in memory: it comes from the cache or a build)."""
    return FastBackend().kernel(problem[0], False)


def assert_solves(k, problem, reference):
    for a, b in zip(k.run(problem[1], problem[2], 30), reference):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def library(cache):
    (lib,) = cache.glob("kernel_*.so")
    return lib


def sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@requires_compiler
def test_a_build_is_private_records_its_hash_and_is_loaded_from_the_cache(cache, problem, reference, loaded):
    assert kernel(problem).compiled
    lib = library(cache)
    assert stat.S_IMODE(cache.stat().st_mode) == 0o700
    assert lib.with_suffix(".sha256").read_text() == sha256(lib)
    assert loaded == [(lib.stat().st_ino, sha256(lib))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = kernel(problem)
    assert loaded[1] == loaded[0]  # the same file: not rebuilt
    assert_solves(again, problem, reference)


@requires_compiler
def test_a_build_under_a_permissive_umask_is_trusted_next_time(cache, problem):
    previous = os.umask(0o002)
    try:
        assert kernel(problem).compiled
    finally:
        os.umask(previous)
    lib = library(cache)
    assert not lib.stat().st_mode & 0o022 and not lib.with_suffix(".sha256").stat().st_mode & 0o022
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert kernel(problem).compiled


# Every tampering writes a new file: rewriting the one this process has loaded would change its
# mapped code under it.


def _replace(lib, data):
    lib.unlink()
    lib.write_bytes(data)


def _corrupt(lib, _):
    data = bytearray(lib.read_bytes())
    data[len(data) // 2] ^= 0xFF
    _replace(lib, bytes(data))


def _foreign(lib, _):
    other, _, _, _ = window_problems(1, 2, 3, Constraints())
    assert FastBackend().kernel(other, False).compiled
    (foreign,) = set(lib.parent.glob("kernel_*.so")) - {lib}  # another kernel's library, under this one's name
    _replace(lib, foreign.read_bytes())


def _unloadable(lib, _):  # recorded as built, but not a library
    _replace(lib, b"not an ELF file")
    lib.with_suffix(".sha256").write_text(sha256(lib))


def _other_users(lib, _):
    os.chown(lib, 4242, -1)


TAMPERED = {
    "corrupt": (_corrupt, "content is not the recorded build's"),
    "foreign": (_foreign, "content is not the recorded build's"),
    "group-writable": (lambda lib, _: lib.chmod(0o775), "writable by group or others"),
    "other-writable record": (lambda lib, _: lib.with_suffix(".sha256").chmod(0o646), "writable by group or others"),
    "another user's": (_other_users, "owned by uid 4242"),
    "a link": (lambda lib, _: (lib.unlink(), lib.symlink_to(Path(os.devnull))), "a symbolic link"),
    "unloadable": (_unloadable, "it does not load"),
    "unrecorded garbage": (lambda lib, _: (_replace(lib, b"junk"), lib.with_suffix(".sha256").unlink()), None),
}


@requires_compiler
@pytest.mark.parametrize("tampering", sorted(TAMPERED))
def test_a_tampered_cached_library_is_not_loaded_but_rebuilt(cache, problem, reference, loaded, tampering):
    if tampering == "another user's" and not ROOT:
        pytest.skip("giving a file to another user needs root")
    tamper, message = TAMPERED[tampering]
    assert kernel(problem).compiled
    lib = library(cache)
    tamper(lib, problem)
    bad = (lib.lstat().st_ino, None if lib.is_symlink() else sha256(lib))
    loaded.clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rebuilt = kernel(problem)
    if message is None:  # a library without a record (an older cache's) is rebuilt silently
        assert not caught
    else:
        (warning,) = caught
        assert "refusing the cached kernel" in str(warning.message) and message in str(warning.message)
    tried = [bad] if tampering == "unloadable" else []  # its hash was right: dlopen refused it
    record = lib.with_suffix(".sha256").read_text()
    assert rebuilt.compiled and loaded == [*tried, (lib.stat().st_ino, record)] and sha256(lib) == record
    assert_solves(rebuilt, problem, reference)


@requires_compiler
@pytest.mark.parametrize("fault", ["writable by others", "a file"])
def test_a_cache_directory_that_is_not_private_is_not_used(cache, problem, reference, loaded, fault):
    if fault == "a file":
        cache.write_text("")
    else:
        cache.mkdir(mode=0o777)
        cache.chmod(0o777)  # past the umask
    with pytest.warns(UserWarning, match=f"not using the kernel cache {cache}.*building privately"):
        k = kernel(problem)
    assert k.compiled and len(loaded) == 1
    assert cache.is_file() or not any(cache.iterdir())  # built elsewhere, nothing left in it
    assert_solves(k, problem, reference)


def test_without_a_compiler_the_kernel_runs_on_the_vm(cache, problem, reference, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no compiler is an expected setup, not a fault
        k = kernel(problem)
    assert not k.compiled and not cache.exists()
    assert_solves(k, problem, reference)


@pytest.mark.parametrize("compiler", ["/nonexistent/cc", "false"])
def test_a_compiler_that_fails_leaves_the_kernel_on_the_vm(cache, problem, reference, monkeypatch, compiler):
    monkeypatch.setenv("CC", compiler)
    with pytest.warns(UserWarning, match="the compiled kernel failed.*using CasADi's VM"):
        k = kernel(problem)
    assert not k.compiled and not list(cache.glob("kernel_*"))
    assert_solves(k, problem, reference)


@requires_compiler
def test_a_library_that_never_loads_leaves_the_kernel_on_the_vm(cache, problem, reference, monkeypatch):
    def refuse(path, *args, **kwargs):
        raise OSError(f"{path}: cannot open shared object file")

    monkeypatch.setattr(ctypes, "CDLL", refuse)
    with pytest.warns(UserWarning, match="the compiled kernel failed.*cannot open shared object"):
        k = kernel(problem)
    assert not k.compiled and not list(cache.glob("kernel_*"))  # nothing published that does not load
    assert_solves(k, problem, reference)
