# SPDX-License-Identifier: MIT
"""`lgp reproduce fig12 --small`: the efficiency study's files, the row structure and the
paper's qualitative claim (the L-GP is more data-efficient than the standard GP)."""

import json

import numpy as np
import pytest

from lagrangian_gp.studies.registry import run


# one xdist worker runs every module on the small iiwa study: they share its fit (study_runner)
pytestmark = pytest.mark.xdist_group("iiwa_study")


@pytest.mark.slow
def test_fig12_small(tmp_path, study_runner):
    run("fig12", tmp_path, small=True, runner=study_runner)
    m = json.loads((tmp_path / "fig12.json").read_text())
    assert (tmp_path / "fig12_efficiency.png").exists() and (tmp_path / "fig12.npz").exists()
    sizes = m["setup"]["data_sizes"]
    for model in ("segp", "lgp"):
        assert [r["D"] for r in m[model]] == sizes
        for r in m[model]:
            assert set(r["predict_mean_cov"]) >= {"median_us", "p25_us", "p75_us", "repeats"}
            assert all(np.isfinite(r[s]["rms_Nm"]) for s in ("train", "val"))
    # LS: either a result or a stated reason (too few samples for the regressor's rank)
    assert all(("val" in r) != ("skipped" in r) for r in m["ls"])
    # the L-GP generalises better than the standard GP at every size (paper Fig. 12)
    for a, b in zip(m["lgp"], m["segp"]):
        assert a["val"]["rms_Nm"] < b["val"]["rms_Nm"]
    sp = m["sparse_lgp"]
    assert sp["D"] > max(sizes) and sp["n_inducing"] > 0 and np.isfinite(sp["val"]["rms_Nm"])
    with np.load(tmp_path / "fig12.npz") as f:
        z = dict(f)
    np.testing.assert_array_equal(z["lgp_D"], sizes)
