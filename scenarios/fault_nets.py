"""Harmful nets for fault injection: what a wrong net looks like to NN-ADRC.

A variant's ``net`` table (the ``faults`` campaign, :mod:`scenarios.campaign`) names one::

    net = { kind = "scaled", factor = -1.0 }          # the output times factor (-1: negated)
    net = { kind = "random", seed = 3, bound = 200.0 }   # random weights, |output| <= bound
    net = { kind = "nan" }                            # every weight NaN
    net = { kind = "other_plant" }                    # the net trained on the other plant

``scaled`` multiplies the output normalisation (``y_mean``, ``y_std``), so the net's output is
exactly ``factor`` times the shipped one's; ``random`` draws the weights of
:class:`~adaptive.nn.MlpCompensator` from ``seed``, keeps the shipped input normalisation and
sets ``y_std`` so that the largest output over :data:`RANDOM_POINTS` seeded points of the
shipped net's input envelope is ``bound`` [rad/s^2]; ``nan`` keeps the normalisation and sets
every weight to NaN. Each keeps the shipped net's input envelope (the monitor's envelope
check). ``other_plant`` is a choice of weights file, resolved by the campaign.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from codegen import validation as check
from codegen.validation import ParameterError

if TYPE_CHECKING:                       # torch: imported only where a net is changed
    from adaptive.nn.mlp import MlpCompensator

__all__ = ["harmful_net", "check_net_spec", "NET_KINDS", "RANDOM_POINTS", "MAX_FACTOR",
           "MAX_RANDOM_BOUND"]

#: Kinds of harmful net and their keys besides ``kind``.
NET_KINDS: dict[str, set[str]] = {"scaled": {"factor"}, "random": {"seed", "bound"},
                                  "nan": set(), "other_plant": set()}
#: Points of the input envelope on which a random net is scaled to its bound.
RANDOM_POINTS = 4096
#: Largest |factor| of a scaled net.
MAX_FACTOR = 100.0
#: Largest output bound of a random net [rad/s^2].
MAX_RANDOM_BOUND = 1e4


def check_net_spec(raw: Any, src: str, section: str) -> dict[str, Any]:
    """A variant's ``net`` table, checked (``src`` names the file, ``section`` the table,
    e.g. ``variants.negated.net``).

    Raises
    ------
    ParameterError
        Not a table, an unknown kind or key, or a value out of range.
    """
    where = f"{src}: {section}"
    if not isinstance(raw, Mapping):
        raise ParameterError(f"{where} = {raw!r} must be a table with kind = one of "
                             f"{sorted(NET_KINDS)}")
    kind = check.choice(raw.get("kind"), f"{where}.kind", sorted(NET_KINDS))
    check.require_keys(raw, {"kind", *NET_KINDS[kind]}, src, section=section)
    spec: dict[str, Any] = {"kind": kind}
    if kind == "scaled":
        spec["factor"] = check.number(raw["factor"], f"{where}.factor", -MAX_FACTOR,
                                      MAX_FACTOR)
        if spec["factor"] == 0.0:
            raise ParameterError(f"{where}.factor = 0 is the zero net (the legacy ADRC), not a "
                                 "harmful one; allowed: [-100, 0) or (0, 100]")
    elif kind == "random":
        spec["seed"] = check.integer(raw["seed"], f"{where}.seed", 0)
        spec["bound"] = check.number(raw["bound"], f"{where}.bound", 0.0, MAX_RANDOM_BOUND,
                                     lo_open=True, unit="rad/s^2")
    return spec


def harmful_net(net: MlpCompensator, spec: Mapping[str, Any]) -> MlpCompensator:
    """A harmful copy of ``net`` (``spec`` from :func:`check_net_spec`; not ``other_plant``).

    The copy's buffers are written directly: a negative ``y_std`` or NaN weights are what the
    fault is, which :meth:`~adaptive.nn.MlpCompensator.set_normalisation` would refuse.
    """
    import torch

    from adaptive.nn.mlp import MlpCompensator

    kind = spec["kind"]
    if kind == "other_plant":
        raise ValueError("other_plant is a choice of weights file, not a change of a net")
    out = copy.deepcopy(net)
    with torch.no_grad():
        if kind == "scaled":
            out.y_mean_.mul_(spec["factor"])
            out.y_std_.mul_(spec["factor"])
        elif kind == "nan":
            out.weights_.fill_(float("nan"))
        else:
            rnd = MlpCompensator(net.layout, seed=int(spec["seed"]))
            out.weights_.copy_(rnd.weights_)
            out.y_mean_.zero_()
            out.y_std_.fill_(1.0)
            env = net.input_envelope_
            if env is None:             # no envelope stored: +- 3 std of the training inputs
                mean, std = net.x_mean_.numpy(), net.x_std_.numpy()
                env = np.array([mean - 3 * std, mean + 3 * std])
            rng = np.random.default_rng(int(spec["seed"]))
            points = rng.uniform(env[0], env[1], (RANDOM_POINTS, net.layout.n_in))
            peak = np.max(np.abs(out.predict(points)), axis=0)
            out.y_std_.copy_(torch.as_tensor(spec["bound"] / np.maximum(peak, 1e-300)))
    return out
