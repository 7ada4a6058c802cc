"""Fitting scene parameters to target motion with optax.

A fit has three parts: which parameters are trainable (:func:`param`: any leaves or
subtrees of the scene and/or the initial state, with a constraint and optional sharing),
a loss on the trajectory (:func:`positions`, :func:`frames`, :func:`final_state`, or any
function via :func:`custom`), and an optax optimiser. :class:`Problem` ties them to a
rollout (``dt``, ``steps``, ``save_every``, gradient checkpointing, truncated windows);
:func:`fit` runs the optimisation, prints progress, records history and can save and
resume from a file.

>>> import jaxpba as jp, optax, numpy as np
>>> true = jp.chain(3, ks=40.0, gravity=None)
>>> v0 = np.zeros((3, 3)); v0[2, 0] = 0.5
>>> target = jp.simulate(true, true.initial_state(v0), 1e-2, 40, save_every=10)
>>> guess = jp.chain(3, ks=100.0, gravity=None)
>>> prob = jp.fit.Problem.create(guess, guess.initial_state(v0),
...     {"ks": jp.fit.param(lambda sc, st: sc.effects[0].ks, jp.fit.positive())},
...     loss=jp.fit.positions(target), dt=1e-2, steps=40, save_every=10)
>>> res = jp.fit.fit(prob, optax.lbfgs(), 40)
>>> bool(np.allclose(res.values["ks"], 40.0, rtol=1e-3))
True

Parameters are held as *raw* unconstrained arrays: ``positive()`` trains ``log p``,
``bounded(lo, hi)`` trains a logit, ``clipped(lo, hi)`` projects after each update.
``share`` ties several selected leaves (or several elements of one leaf) to one value.

Long horizons: ``checkpoint=True`` rematerialises each saved frame's steps in reverse
mode, so memory grows with ``steps / save_every + save_every`` states (pick
``save_every`` near ``sqrt(steps)``); ``window=W`` truncates backpropagation to windows of
``W`` steps (the state entering a window is a constant for the gradient); ``fit(...,
clip_norm=c)`` clips gradients by global norm.

Stopping: ``fit(..., loss_tol=, grad_tol=, param_rtol=)``; ``FitResult.reason`` says
why it stopped. ``progress=True`` shows a bar (tqdm if installed).

Fit state on disk (``save_path``/``checkpoint_every`` and ``resume_from``) is one
:mod:`jaxpba.io` ``.npz`` (checksummed) with the raw parameters, optimiser state,
iteration and history, and a fingerprint of the problem; a corrupt file or one written by
a different fit (other scene values, target, loss, parameters or optimiser) raises
:class:`CheckpointError`.

Modules: :mod:`~jaxpba.fit.params` (constraints, selection), :mod:`~jaxpba.fit.losses`,
:mod:`~jaxpba.fit.rollout` (truncated backpropagation), :mod:`~jaxpba.fit.problem`,
:mod:`~jaxpba.fit.step` (the optax step), :mod:`~jaxpba.fit.checkpoint` (files),
:mod:`~jaxpba.fit.loop` (:func:`fit`).
"""
from .checkpoint import CheckpointError, fingerprint, load_fit_state, save_fit_state
from .losses import Loss, custom, final_state, frames, positions
from .loop import STOP_REASONS, FitResult, FitSaveError, History, fit
from .params import Constraint, Param, bounded, clipped, identity, is_trainable_leaf, param, positive
from .problem import Problem
from .rollout import rollout
from .step import make_step

__all__ = ["Constraint", "identity", "positive", "bounded", "clipped", "Param", "param", "is_trainable_leaf",
           "Loss", "positions", "frames", "final_state", "custom", "Problem", "History",
           "FitResult", "fit", "make_step", "CheckpointError", "FitSaveError", "save_fit_state", "load_fit_state",
           "fingerprint", "rollout", "STOP_REASONS"]
