# SPDX-License-Identifier: MIT
"""Strict JAX settings and shared (session-scoped) fitted models: JAX compiles are the hidden
cost of this suite, so every test that needs a fitted L-GP reuses one of these."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# The suite's memory budget, 2.2 GB summed over its processes (target 3 GB; a test's own peak
# comes on top), is shared by the pytest-xdist workers (the README's command runs two). Each
# worker drops JAX's caches when it holds more than its share after a test, and above 0.75 of
# that after a module. With the suite's own compilation cache a dropped program is reloaded, not
# recompiled. One process (no -n) has the limits 2.2 and 1.5 GB. The reproductions the tests run
# drop the caches above 1.5 GB before each reproduction (the CLI's default is 2 GB).
SUITE_BUDGET_GB = 2.2
_WORKERS = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
TEST_LIMIT_GB = SUITE_BUDGET_GB / _WORKERS
MODULE_LIMIT_GB = min(1.5, 0.75 * TEST_LIMIT_GB)
os.environ.setdefault("LAGRANGIAN_GP_RELEASE_GB", "1.5")
# The suite compiles as on a fresh machine: its own, empty JAX compilation cache for this run
# (shared by its processes: the xdist workers and the CLI subprocesses inherit the variable),
# removed at the end. LAGRANGIAN_GP_CACHE_DIR set before pytest starts wins (``default``: the
# user's cache, for a faster inner loop; ``off``: no persistent cache).
_OWN_CACHE = None
if "LAGRANGIAN_GP_CACHE_DIR" not in os.environ:
    import tempfile

    _OWN_CACHE = tempfile.mkdtemp(prefix="lagrangian-gp-test-cache-")
    os.environ["LAGRANGIAN_GP_CACHE_DIR"] = _OWN_CACHE

# XLA:CPU compiles this suite's many small programs about a fifth faster with the library's
# fast-compile options (lagrangian_gp._compile.FAST_COMPILE_CPU, its older loop-fusion emitters;
# the suite is compile-bound: docs/benchmarks.md, "The test suite"), so the suite sets them for
# the whole process. The library itself sets them only on the exact fit's objective, and
# test_compile compares that program with XLA's default code generation. A jaxlib that no longer
# knows a flag would abort at start-up, so they are probed once, in a subprocess. (Importing the
# package starts no JAX backend: XLA_FLAGS still counts.)
from lagrangian_gp._compile import FAST_COMPILE_CPU  # noqa: E402

SUITE_XLA_FLAGS = " ".join(f"--{name}={str(value).lower()}" for name, value in FAST_COMPILE_CPU.items())


def _with_suite_flag(flags: str) -> str:
    if any(name in flags for name in FAST_COMPILE_CPU):
        return flags
    import subprocess
    import sys

    probe = [sys.executable, "-c", "import jax.numpy as jnp; jnp.ones(2).block_until_ready()"]
    env = dict(os.environ, XLA_FLAGS=f"{flags} {SUITE_XLA_FLAGS}".strip(), JAX_PLATFORMS="cpu")
    try:
        ok = subprocess.run(probe, env=env, capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.SubprocessError):  # no probe, no flag: XLA's defaults
        ok = False
    return env["XLA_FLAGS"] if ok else flags


os.environ["XLA_FLAGS"] = _with_suite_flag(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import lagrangian_gp as lgp  # noqa: E402

lgp.configure()  # float64 (set above as well) and the suite's own compilation cache
from lagrangian_gp.robots import TwoLinkArm  # noqa: E402
from lagrangian_gp.studies.common import release_compiled_programs, resident_gb, return_freed_memory  # noqa: E402

N_BATCH = 16  # the one batch size used for batched queries (one compile per method)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """After each test module: drop JAX's compiled programs if this process nears the kernel's
    memory-mapping limit (about 20 mappings per XLA:CPU executable; past Linux's default 65 530
    XLA crashes with a segmentation fault) or holds more than MODULE_LIMIT_GB (JAX's caches keep
    memory alive; the suite's peak target is 3 GB), and return freed heap memory to the system
    (glibc keeps it otherwise: the resident memory would stay at every module's peak)."""
    yield
    release_compiled_programs(max_resident_gb=MODULE_LIMIT_GB)
    return_freed_memory()


@pytest.fixture(autouse=True)
def _bound_resident_memory():
    """After each test: the same release above TEST_LIMIT_GB (this process's share of the
    suite's budget), so that one heavy module (test_detection grows by 1.3 GB) does not carry
    the processes past the suite's 3 GB target before its end."""
    yield
    if release_compiled_programs(fraction=0.9, max_resident_gb=TEST_LIMIT_GB):
        return_freed_memory()


def two_link_data(rng, D, *, sigma_tau=0.0, sigma_ddq=0.0, qlim=1.0):
    robot = TwoLinkArm()
    q = rng.uniform(-qlim, qlim, (D, 2))
    dq = rng.uniform(-1.5, 1.5, (D, 2))
    ddq = rng.uniform(-4, 4, (D, 2))
    tau = np.asarray(jax.vmap(robot.torque)(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)))
    tau = tau + sigma_tau * rng.standard_normal(tau.shape)
    ddq_m = ddq + sigma_ddq * rng.standard_normal(ddq.shape)
    return q, dq, ddq_m, tau


# Hyperparameters close to a fitted optimum for the two-link arm (avoids a long fit per test run).
TWO_LINK_HP = {
    "kin_chol": [4.0, 0.5, 0.05],
    "kin_ls": [3.5],
    "grav_std": [20.0],
    "grav_ls": [2.0, 2.5],
    "visc_std": [1.0, 1.0],
    "visc_ls": [5.0, 5.0],
}


@pytest.fixture(scope="session")
def robot():
    return TwoLinkArm()


@pytest.fixture(scope="session")
def two_link_model():
    """An L-GP conditioned on 40 noisy two-link samples (zero prior mean)."""
    rng = np.random.default_rng(0)
    data = two_link_data(rng, 40, sigma_tau=0.05, sigma_ddq=0.01)
    model = lgp.fit(
        *data, noise_tau=0.05**2, noise_ddq=0.01**2, hyperparameters=TWO_LINK_HP, optimize=False
    )
    return model, data


@pytest.fixture(scope="session")
def query_states():
    rng = np.random.default_rng(123)
    q = rng.uniform(-1, 1, (N_BATCH, 2))
    dq = rng.uniform(-1.5, 1.5, (N_BATCH, 2))
    ddq = rng.uniform(-4, 4, (N_BATCH, 2))
    return q, dq, ddq


if os.environ.get("LGP_RSS_LOG"):  # diagnostics: peak and current memory after every test
    import resource

    @pytest.fixture(autouse=True)
    def _log_rss(request):
        yield
        rss_kb = int(resident_gb() * 1e6)
        peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        with open(os.environ["LGP_RSS_LOG"], "a") as fh:
            fh.write(f"{request.node.nodeid}\t{rss_kb}\t{peak_kb}\n")


def pytest_unconfigure(config):
    """Remove the run's own compilation cache (only the process that made it does)."""
    if _OWN_CACHE is not None:
        import shutil

        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def study_runner():
    """What the study tests share: one StudyRunner for the session (the small iiwa study, the
    detection and payload runs computed once in the xdist worker of the group "iiwa_study")."""
    from lagrangian_gp.studies.runner import StudyRunner

    with StudyRunner() as runner:
        yield runner
