"""The online trainer's fault-injection hook: every fitted candidate is replaced by the
injected net and accepted without its tests, and the records say so."""

from __future__ import annotations

import numpy as np
from test_nn_online import DT, config, drive, inputs, net  # noqa: F401  (net: a fixture)

from adaptive.nn import MlpCompensator, OnlineTrainer


def test_injected_nets_are_accepted_untested_and_recorded(
        net: MlpCompensator) -> None:  # noqa: F811  (the fixture imported above)
    harmful = MlpCompensator.from_flat(net.layout, net.flat_parameters())
    harmful.y_std_.mul_(10.0)                        # ten times the net: far off the plant
    harmful.y_mean_.mul_(10.0)
    seen: list[int] = []

    def inject(candidate: MlpCompensator, index: int) -> MlpCompensator:
        assert candidate is not harmful              # a fitted candidate comes in
        seen.append(index)
        return harmful

    trainer = OnlineTrainer(config(output_bound=1e-3), DT, net, inject=inject)
    drive(trainer, 8, lambda k: 1.0)                 # the net already fits: nothing to learn
    fitted = [r for r in trainer.records if r.n_train > 0]
    assert fitted and seen == [r.index for r in fitted]
    for rec in fitted:
        assert rec.status == "accepted"
        assert rec.reason == "fault injection: candidate replaced, tests skipped"
        assert rec.max_abs_output > 1e-3             # the output bound would have refused it
    # and the held-out error: against the shipped net first, then it runs itself
    assert fitted[0].holdout_loss_new > 10 * fitted[0].holdout_loss_old
    assert trainer.activations
    np.testing.assert_array_equal(trainer.theta_, harmful.flat_parameters())
    X = inputs(np.arange(0, 2000, 10))
    np.testing.assert_allclose(trainer.model_.predict(X), 10.0 * net.predict(X), rtol=1e-12)
    # the same trainer without the hook refuses every candidate on the output bound
    plain = OnlineTrainer(config(output_bound=1e-3), DT, net)
    drive(plain, 8, lambda k: 1.0)
    assert plain.records and all(r.status == "rejected" and "exceeds the bound" in r.reason
                                 for r in plain.records)
