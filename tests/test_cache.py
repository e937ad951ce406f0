# SPDX-License-Identifier: MIT
"""The persistent compilation cache ``lagrangian_gp.configure()`` sets up (``lagrangian_gp._cache``),
and an import that changes nothing."""

import json
import os
import subprocess
import sys

import pytest

PROBE = """
import json, jax, jax.numpy as jnp
import lagrangian_gp
lagrangian_gp.configure()
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # cache even this small program
f = jax.jit(lambda x: jnp.linalg.cholesky(x @ x.T + 3.0 * jnp.eye(x.shape[0])))
f(jnp.ones((40, 40))).block_until_ready()
print(json.dumps({"dir": jax.config.jax_compilation_cache_dir, "max_size": jax.config.jax_compilation_cache_max_size}))
"""


def _probe(env_cache):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("LAGRANGIAN_GP_CACHE_DIR", None)
    if env_cache is not None:
        env["LAGRANGIAN_GP_CACHE_DIR"] = str(env_cache)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_cache_is_bounded_locked_and_adopts_old_entries(tmp_path):
    from lagrangian_gp._cache import MAX_SIZE_BYTES

    folder = tmp_path / "jax"
    folder.mkdir()
    (folder / "old-entry-cache").write_bytes(b"x" * 10)  # written by an unbounded cache: no -atime
    got = _probe(folder)
    assert got == {"dir": str(folder), "max_size": MAX_SIZE_BYTES}
    # the bounded cache locks the folder, every entry has its access time (eviction order)
    assert (folder / ".lockfile").exists()
    entries = sorted(p.name[: -len("-cache")] for p in folder.glob("*-cache"))
    assert len(entries) >= 2  # the old entry and the probe's compilation
    assert all((folder / f"{k}-atime").exists() for k in entries)
    # an entry written later without its access time (an older version sharing the folder) is
    # adopted by the next process, which reads the same folder without error
    (folder / "late-entry-cache").write_bytes(b"y" * 10)
    assert _probe(folder)["dir"] == str(folder)
    assert (folder / "late-entry-atime").exists()


def test_import_changes_nothing_and_the_calls_say_what_to_do():
    """Importing the package leaves JAX as it was (float32, no cache); fit, load and the
    observers then refuse with the call to make; configure() turns on both."""
    code = """
import json, jax, numpy as np
import lagrangian_gp as lgp
from lagrangian_gp.robots import TwoLinkArm
from lagrangian_gp.observers import MomentumObserver
state = {"x64": bool(jax.config.jax_enable_x64), "cache": jax.config.jax_compilation_cache_dir}
errors = []
for call in (lambda: lgp.fit(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2))),
             lambda: lgp.load("missing.npz"),
             lambda: MomentumObserver(TwoLinkArm()).init(0.0, np.zeros(2), np.zeros(2))):
    try:
        call()
    except lgp.errors.ConfigurationError as exc:
        errors.append(str(exc))
lgp.configure()
state.update(after=bool(jax.config.jax_enable_x64), errors=errors)
print(json.dumps(state))
"""
    env = dict(os.environ, JAX_PLATFORMS="cpu", LAGRANGIAN_GP_CACHE_DIR="off")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["x64"] is False and got["cache"] is None and got["after"] is True
    assert len(got["errors"]) == 3 and all("lagrangian_gp.configure()" in e for e in got["errors"])


def test_cache_can_be_disabled(tmp_path):
    assert _probe("off") == {"dir": None, "max_size": -1}


def test_default_folder(monkeypatch, tmp_path):
    from lagrangian_gp._cache import cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv("LAGRANGIAN_GP_CACHE_DIR", "default")
    assert cache_dir() == tmp_path / "lagrangian_gp" / "jax"
    monkeypatch.setenv("LAGRANGIAN_GP_CACHE_DIR", "~/x")
    assert str(cache_dir()).endswith("/x") and "~" not in str(cache_dir())
    monkeypatch.delenv("LAGRANGIAN_GP_CACHE_DIR")
    assert cache_dir() == tmp_path / "lagrangian_gp" / "jax"  # on unless disabled
    monkeypatch.setenv("LAGRANGIAN_GP_CACHE_DIR", "off")
    assert cache_dir() is None


def test_compiled_programs_are_released_near_the_mapping_limit(monkeypatch):
    import jax
    import jax.numpy as jnp

    from lagrangian_gp.studies import common

    f = jax.jit(lambda x: 2.0 * x)
    f(jnp.ones(3))
    assert f._cache_size() == 1
    monkeypatch.setattr(common, "_mapped_regions", lambda: (10, 100))
    assert not common.release_compiled_programs() and f._cache_size() == 1
    monkeypatch.setattr(common, "_mapped_regions", lambda: (60, 100))
    assert common.release_compiled_programs() and f._cache_size() == 0
    # or above a resident-memory limit (the test suite's 1.5 GB after each module)
    f(jnp.ones(3))
    monkeypatch.setattr(common, "_mapped_regions", lambda: (10, 100))
    monkeypatch.setattr(common, "resident_gb", lambda: 2.0)
    assert not common.release_compiled_programs(max_resident_gb=2.5) and f._cache_size() == 1
    assert common.release_compiled_programs(max_resident_gb=1.5) and f._cache_size() == 0
    monkeypatch.undo()
    assert common.resident_gb() == 0.0 or 0.01 < common.resident_gb() < 1e3
    n, limit = common._mapped_regions()  # on Linux: this process's mappings and the kernel's limit
    assert (n, limit) == (0, 0) or 0 < n < limit


def test_freed_heap_memory_goes_back_to_the_system():
    """return_freed_memory (called between test modules and reproductions) gives freed heap
    back: 200 MB of heap blocks, 15 of every 16 freed, leave the resident memory high until the
    trim (glibc keeps freed heap for reuse); run in a fresh process so that the numbers are its own."""
    code = """
import gc
from lagrangian_gp.studies.common import return_freed_memory
def rss_mb():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 2**20
blocks = [bytearray(64 * 1024) for _ in range(3200)]
keep = blocks[::16]
del blocks
gc.collect()
before = rss_mb()
ok = return_freed_memory()
print(ok, before, rss_mb(), len(keep))
"""
    if not sys.platform.startswith("linux"):
        pytest.skip("glibc's malloc_trim and /proc: Linux only")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    ok, before, after = out[0] == "True", float(out[1]), float(out[2])
    assert ok
    assert after < before - 100, (before, after)


def test_reproductions_release_limit_from_the_environment(monkeypatch):
    from lagrangian_gp.errors import OptionError
    from lagrangian_gp.studies.registry import RELEASE_GB_DEFAULT, release_limit_gb

    monkeypatch.delenv("LAGRANGIAN_GP_RELEASE_GB", raising=False)
    assert release_limit_gb() == RELEASE_GB_DEFAULT == 2.0
    monkeypatch.setenv("LAGRANGIAN_GP_RELEASE_GB", "0.75")
    assert release_limit_gb() == 0.75
    for bad in ("lots", "-1", "0", "inf", "nan"):
        monkeypatch.setenv("LAGRANGIAN_GP_RELEASE_GB", bad)
        with pytest.raises(OptionError, match="LAGRANGIAN_GP_RELEASE_GB"):
            release_limit_gb()
