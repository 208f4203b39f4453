"""`sdat_sim`'s recipe: no L1 on the continuous groups, the gripper's CE kept at a small weight (0.05),
plain Xavier conv init.

On the quickstart's demonstrations the release's loss (an L1 term on every continuous group) and conv
init (xavier gain 0.1) left the lateral (y) action unencoded: y is ~0 in 42% of the steps, L1's
optimum under uncertainty is the median, which pins such a dim at 0, and the small init keeps the net
near that regime. At weight 1 the gripper CE then slowed the continuous fit (x explained 0.33 at 1,500
steps against 0.78 at 0.2) and bounded the expert-through-SDAT oracle at 44% success; at 0.05 the
gripper is still exact and the oracle reaches 75-95% (two runs). The measurements (real
demonstrations, 1,500-4,000 steps, too slow for the suite) are in configs/tokenizer.py:sdat_sim.
Here: the loss wiring of the recipe and `init_gain`.
"""

import dataclasses

import jax
import numpy as np
import pytest

from mint_jax.configs.tokenizer import get_preset
from mint_jax.errors import ConfigError
from mint_jax.tokenizer.losses import sdat_loss
from mint_jax.tokenizer.model import SDAT


@pytest.fixture(scope="module")
def sim_sdat():
    return get_preset("sdat_sim").sdat


def test_sim_loss_has_no_continuous_l1_but_keeps_the_gripper_ce(sim_sdat):
    """The reconstruction term of `sdat_sim` is the weighted gripper cross-entropy alone (it must not be
    dropped with the L1: a first try with `w_l1 = 0` left the gripper stuck at 'closed')."""
    assert (sim_sdat.w_l1, sim_sdat.branch_weights, sim_sdat.init_gain) == (1.0, (0.0, 0.0, 0.05), 1.0)
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (4, 8, 7)).astype(np.float32)
    a[..., 6] = rng.uniform(size=(4, 8)) < 0.5
    params = SDAT(sim_sdat).init(jax.random.PRNGKey(0), a)["params"]
    out = SDAT(sim_sdat).apply({"params": params}, a)
    _, terms = sdat_loss(sim_sdat, out, a)
    assert float(terms["l1_pos"]) > 0.1 and float(terms["ce_grip"]) > 0.1
    np.testing.assert_allclose(float(terms["rec"]), 0.05 * float(terms["ce_grip"]), rtol=1e-6)

    def continuous_grad(sdat):  # d loss / d (final reconstruction), the partials held fixed
        def f(x):
            return sdat_loss(sdat, {**out, "xhat": x}, a)[0]

        return np.asarray(jax.grad(f)(out["xhat"]))

    # the continuous outputs' gradient is the L2 term's alone, 2 (x - a) / numel; with the L1 it is not
    dims = np.asarray(sim_sdat.layout.continuous_dims)
    n = len(dims)
    l2_only = 2.0 * (np.asarray(out["xhat"])[..., :n] - a[..., dims]) / (4 * 8 * n)
    np.testing.assert_allclose(continuous_grad(sim_sdat)[..., :n], l2_only, rtol=1e-4, atol=1e-7)
    with_l1 = continuous_grad(dataclasses.replace(sim_sdat, branch_weights=()))[..., :n]
    l1_sub = np.sign(np.asarray(out["xhat"])[..., :n] - a[..., dims]) / (4 * 8 * 3)  # mean over each 3-dim group
    np.testing.assert_allclose(with_l1 - l2_only, l1_sub, atol=1e-6)


def test_init_gain_scales_every_conv_kernel(sim_sdat):
    a = np.zeros((1, 8, 7), np.float32)

    def kernels(gain):
        p = SDAT(dataclasses.replace(sim_sdat, init_gain=gain)).init(jax.random.PRNGKey(0), a)["params"]
        return {
            jax.tree_util.keystr(k): np.asarray(v)
            for k, v in jax.tree_util.tree_leaves_with_path(p)
            if k[-1].key == "kernel"
        }

    small, large = kernels(0.1), kernels(1.0)
    convs = [k for k in small if "embed" not in k and "head" not in k]  # the patchwise MLPs keep their init
    assert len(convs) > 20
    for k in convs:
        np.testing.assert_allclose(large[k], 10.0 * small[k], rtol=1e-5, err_msg=k)
    for k in set(small) - set(convs):
        np.testing.assert_array_equal(large[k], small[k], err_msg=k)
    with pytest.raises(ConfigError, match="init_gain"):
        dataclasses.replace(sim_sdat, init_gain=0.0)
