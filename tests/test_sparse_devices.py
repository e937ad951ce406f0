# SPDX-License-Identifier: MIT
"""The sparse L-GP's sums over data chunks sharded across devices: with two (forced) host
devices the fit and the posterior equal the single-device ones, and the program really is split
over both devices. Runs in a child process, because the device count is fixed when JAX starts.

"Equal" is the float64 forward-error bound of the problem (tests/tolerances.py): the sharded
program adds the N·n torque observations in another order and compiles its blocks apart, so its
results may differ by γ_{N·n + m} κ, with κ the larger condition number of the two matrices the
objective factorises (K_uu + jitter and I + A, m × m). The bound is checked to be discriminating:
the same objective without the last chunk of data lies far outside it."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tolerances import rounding

from lagrangian_gp.errors import OptionError
from lagrangian_gp.posterior.sparse import data_devices

CHILD = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
sys.path.insert(0, sys.argv[1])
from conftest import TWO_LINK_HP, two_link_data
import lagrangian_gp as lgp
lgp.configure()
from lagrangian_gp.posterior import sparse as S

devs = jax.devices()
data = two_link_data(np.random.default_rng(5), 200, sigma_tau=0.05, sigma_ddq=0.01)
kw = dict(inducing=4, hyperparameters=dict(TWO_LINK_HP), optimize=False, noise_tau=0.05**2, noise_ddq=0.01**2)
sharded = lgp.fit_sparse(*data, chunk=32, **kw)
single = lgp.fit_sparse(*data, chunk=32, devices=devs[:1], **kw)
reordered = lgp.fit_sparse(*data, chunk=64, devices=devs[:1], **kw)  # same sums, other order of additions
rel = lambda a, b: float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(np.asarray(b))))
qs = [a[::17] for a in data[:3]]
g2, g1, g0 = sharded.torque(*qs), single.torque(*qs), reordered.torque(*qs)
# the objective the fit minimises and its gradient, sharded and not
X = tuple(jnp.asarray(a) for a in data[:3])
args = (sharded.cfg, None, sharded.inducing, X, jnp.asarray(data[3]), sharded.noise_tau, sharded.noise_ddq, sharded.jitter,
        "vfe", 32)
vg = jax.jit(jax.value_and_grad(S.sparse_objective), static_argnums=(1, 2, 8, 9, 10, 11), static_argnames=("devices",))
v2, d2 = vg(sharded.hyperparameters, *args, devices=tuple(devs))
v1, d1 = vg(sharded.hyperparameters, *args, devices=tuple(devs[:1]))
flat = lambda d: np.concatenate([np.ravel(np.asarray(d[k])) for k in sorted(d)])
grad = rel(flat(d2), flat(d1))  # relative to the largest gradient entry
dropped = list(args)
dropped[3] = tuple(a[:-32] for a in X)
dropped[4] = jnp.asarray(data[3])[:-32]
v_drop, _ = vg(sharded.hyperparameters, *dropped, devices=tuple(devs[:1]))
hp = sharded.hyperparameters
Lu = S._kuu_chol(hp, sharded.cfg, sharded.inducing, sharded.jitter)
A = S._statistics(hp, sharded.cfg, None, sharded.inducing, X, jnp.asarray(data[3]), sharded.noise, sharded.jitter, "vfe", Lu,
                  32, devs[:1])[0]
m = A.shape[0]
Lu = np.asarray(Lu)
kappa = max(np.linalg.cond(Lu @ Lu.T), np.linalg.cond(np.eye(m) + np.asarray(A)))
jaxpr = str(jax.make_jaxpr(lambda hp: S.sparse_objective(hp, *args))(sharded.hyperparameters))
print(json.dumps({
    "n_devices": len(devs), "info_devices": [sharded.info["devices"], single.info["devices"]],
    "objective_rel": abs(float(v2 - v1)) / abs(float(v1)), "grad_rel": grad,
    "dropped_chunk_objective_rel": abs(float(v_drop - v1)) / abs(float(v1)),
    "n_terms": int(X[0].shape[0] * X[0].shape[1] + m), "kappa": float(kappa),
    "mean_rel": rel(g2.mean, g1.mean), "cov_rel": rel(g2.cov, g1.cov),
    "reorder_mean_rel": rel(g0.mean, g1.mean), "reorder_cov_rel": rel(g0.cov, g1.cov),
    "shard_map": "shard_map" in jaxpr, "psum": "psum" in jaxpr, "mesh_2": "'data': 2" in jaxpr or "data=2" in jaxpr,
}))
"""


def test_sharded_fit_equals_single_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    tests = str(Path(__file__).parent)
    p = subprocess.run([sys.executable, "-c", CHILD, tests], env=env, capture_output=True, text=True, check=False)
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["n_devices"] == 2 and r["info_devices"] == [2, 1]
    assert r["shard_map"] and r["psum"] and r["mesh_2"], r  # the objective is split over a 2-device mesh
    tol = rounding(r["n_terms"], r["kappa"])
    # the bound tells a sum that lost data from one that was only reordered
    assert r["dropped_chunk_objective_rel"] > 100 * tol, (tol, r)
    # the objective and gradient of the fit, the posterior mean and covariance: within the bound
    for key in ("objective_rel", "grad_rel", "mean_rel", "cov_rel", "reorder_mean_rel", "reorder_cov_rel"):
        assert r[key] <= tol, (key, tol, r)


def test_devices_argument_is_checked():
    assert len(data_devices()) >= 1
    dev = data_devices()[0]
    for bad in ([], ["cpu"], [0], 5, [dev, dev]):
        with pytest.raises(OptionError, match="jax.Device"):
            data_devices(bad)
