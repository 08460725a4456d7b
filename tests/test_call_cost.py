"""A short simulation's fixed cost, cut without changing a bit (issue 14): the vehicle's closed-form
β evaluates the slots' modules once for its two evaluations of G when no slot input involves an
algebraic variable, and a model whose slot does see one evaluates them twice, as before."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from semidae.core.data.signals import random_steps
from semidae.core.flayer.simulate import simulate
from semidae.core.models.reentry import paper_model
from semidae.core.numerics.dae import DEG


def _states():
    model, setup = paper_model()
    alpha = np.stack([random_steps(60, seed=s) for s in (1, 2, 3)])[:, :, None] * DEG
    tr = simulate(model, alpha, setup.y0, t0=setup.t0_s, h=setup.dt_s, backend="numpy")
    M = tr.y.shape[0] * tr.y.shape[1]
    return model, np.broadcast_to(tr.t_s, tr.y.shape[:2]).reshape(M), tr.y.reshape(M, -1), tr.u.reshape(M, -1)


def test_slot_values_given_once_give_the_same_bits_as_evaluating_them_again():
    model, t, y, u = _states()
    S = model.slot_values_free_of_z(t, y, u)
    assert S is not None and S.shape == (len(y), len(model.slots))
    for z in (np.zeros((len(y), 1)), np.full((len(y), 1), np.pi / 2), np.full((len(y), 1), 0.3)):
        plain = model.evaluate(t, y, z, u)
        given = model.evaluate(t, y, z, u, slot_values=S)
        assert np.array_equal(plain.G, given.G) and np.array_equal(plain.f, given.f)
    # with a Jacobian the slots are evaluated with their gradients: the values given are not used
    jac = model.evaluate(t[:3], y[:3], np.zeros((3, 1)), u[:3], jacobian=True, slot_values=np.full((3, 3), np.nan))
    assert np.all(np.isfinite(jac.G)) and np.all(np.isfinite(jac.f_y))
    # the closed-form β, row by row and as one batch, is the consistent one (G = 0 to roundoff)
    beta = model.algebraic_guess(t, y, u, step=0)
    G = model.evaluate(t, y, beta, u).G
    assert np.max(np.abs(G)) <= 1e-12 * np.max(np.abs(model.evaluate(t, y, np.zeros_like(beta), u).G))
    assert all(np.array_equal(beta[k:k + 1], model.algebraic_guess(t[k:k + 1], y[k:k + 1], u[k:k + 1], step=0))
               for k in range(0, len(y), 17))


def test_a_slot_whose_input_involves_an_algebraic_variable_is_evaluated_at_each_z():
    model, t, y, u = _states()
    (_, beta), = model.algebraic
    seeing = copy.copy(model)  # the lift slot's input written as a stored model keeps it: text
    seeing.slots = (dataclasses.replace(model.slots[0], inputs=(f"alpha + 0*{beta}",)), *model.slots[1:])
    seeing.__dict__.pop("_slots_see_z", None)
    assert seeing.slot_values_free_of_z(t, y, u) is None
    assert model.slot_values_free_of_z(t, y, u) is not None  # the original is untouched


def test_a_kernel_reduced_to_one_output_computes_it_with_the_same_bits():
    from semidae.core.kernels.codegen import kernel_output
    from semidae.core.modules.laws import LAWS, ExpressionLaw

    model, t, y, u = _states()
    full = model._kernels_for(model.index1_form).values
    only_G = kernel_output(full, "G")
    assert "f[" not in only_G.source and len(only_G.source) < len(full.source)
    S = model.slot_values_free_of_z(t, y, u)
    for z in (np.zeros((len(y), 1)), np.full((len(y), 1), 0.4)):
        tcol = t.reshape(-1, 1)
        assert np.array_equal(only_G(tcol, y, z, u, model.constant_values, S),
                              full(tcol, y, z, u, model.constant_values, S)[1])
        assert np.array_equal(model.algebraic_residual(t, y, z, u), model.evaluate(t, y, z, u).G)
    x = np.random.default_rng(3).uniform(0.05, 1.5, (257, 1))  # inside every law's domain
    for name in sorted(LAWS):
        law = ExpressionLaw(name)
        xs = np.repeat(x, len(law.law.inputs), axis=1)
        assert np.array_equal(law.value(xs), law.value_and_grads(xs)[0], equal_nan=True), name
