"""EnsembleModelLoss, tested the way TorchRL tests its losses (test/objectives/test_*.py)."""

from __future__ import annotations

import pytest
import torch as th

pytest.importorskip("torchrl")

from aif_core import bootstrap_indices, ensemble_loss, reward_loss  # noqa: E402
from torchrl_aif import EnsembleModelLoss  # noqa: E402


def _grads_only_in(loss_value, owner, others):
    loss_value.backward()
    owned = list(owner.parameters())
    assert owned and all(p.grad is not None and p.grad.abs().sum() > 0 for p in owned)
    for module in others:
        assert all(p.grad is None for p in module.parameters())


class TestEnsembleModelLoss:
    def test_default_keys(self, make_world_model):
        loss = EnsembleModelLoss(make_world_model())
        keys = loss.tensor_keys
        assert keys.observation == "observation"
        assert keys.action == "action"
        assert keys.next_observation == ("next", "observation")
        assert keys.reward == ("next", "reward")
        assert loss.in_keys == ["observation", "action", ("next", "observation"), ("next", "reward")]
        assert loss.out_keys == ["loss_dynamics", "dynamics_nll", "loss_reward"]

    def test_set_keys(self, make_world_model, transitions):
        loss = EnsembleModelLoss(make_world_model())
        loss.set_keys(observation="obs", next_observation=("next", "obs"))
        assert loss.tensor_keys.observation == "obs"
        assert "obs" in loss.in_keys and ("next", "obs") in loss.in_keys
        td = transitions()
        td.rename_key_("observation", "obs")
        td.rename_key_(("next", "observation"), ("next", "obs"))
        assert th.isfinite(loss(td)["loss_dynamics"])
        loss.set_keys(observation=None)  # None restores the default
        assert loss.tensor_keys.observation == "observation"
        with pytest.raises(ValueError, match="not an accepted tensordict key"):
            loss.set_keys(not_a_key="x")

    def test_loss_dynamics_grads_only_ensemble(self, make_world_model, transitions):
        wm = make_world_model()
        out = EnsembleModelLoss(wm)(transitions())
        _grads_only_in(out["loss_dynamics"], wm.ensemble, [wm.reward_model])

    def test_loss_reward_grads_only_reward_model(self, make_world_model, transitions):
        wm = make_world_model()
        out = EnsembleModelLoss(wm)(transitions())
        _grads_only_in(out["loss_reward"], wm.reward_model, [wm.ensemble])

    def test_logged_entries_have_no_grad(self, make_world_model, transitions):
        out = EnsembleModelLoss(make_world_model())(transitions())
        assert not out["dynamics_nll"].requires_grad

    def test_kwargs_equal_tensordict_call(self, make_world_model, transitions):
        loss = EnsembleModelLoss(make_world_model())
        td = transitions()
        loss.fit_normalizers(td)
        th.manual_seed(3)
        out = loss(td)
        th.manual_seed(3)
        values = loss(
            observation=td["observation"],
            action=td["action"],
            next_observation=td["next", "observation"],
            next_reward=td["next", "reward"],
        )
        assert len(values) == len(loss.out_keys)
        for key, value in zip(loss.out_keys, values):
            th.testing.assert_close(value, out[key])

    def test_ndim_batch_equals_flat(self, make_world_model, transitions):
        loss = EnsembleModelLoss(make_world_model())
        td = transitions(batch_size=(4, 8))
        loss.fit_normalizers(td)
        th.manual_seed(5)
        out_nd = loss(td)
        th.manual_seed(5)
        out_flat = loss(td.reshape(-1))
        for key in out_nd.keys(True, True):
            th.testing.assert_close(out_nd[key], out_flat[key])

    def test_equals_core_losses(self, make_world_model, transitions):
        # The adapter only gathers tensors: the numbers are aif_core's ensemble_loss and reward_loss.
        wm = make_world_model(action_spec=None)
        loss = EnsembleModelLoss(wm)
        td = transitions()
        loss.fit_normalizers(td)
        th.manual_seed(1)
        out = loss(td)
        obs, act, nxt = td["observation"], td["action"], td["next", "observation"]
        th.manual_seed(1)
        idx = bootstrap_indices(th.arange(32), wm.ensemble.ensemble_size)
        expected, _ = ensemble_loss(wm.ensemble, obs[idx], act[idx], wm.ensemble.delta_targets(obs, nxt)[idx])
        th.testing.assert_close(out["loss_dynamics"], expected)
        th.testing.assert_close(
            out["loss_reward"], reward_loss(wm.reward_model, obs, act, td["next", "reward"][:, 0])
        )

    def test_bootstrap_resamples_per_member(self, make_world_model, transitions):
        loss = EnsembleModelLoss(make_world_model())
        td = transitions()
        a, b = loss(td)["loss_dynamics"], loss(td)["loss_dynamics"]
        assert not th.allclose(a, b)  # fresh resample per batch
        loss.bootstrap = False
        a, b = loss(td)["loss_dynamics"], loss(td)["loss_dynamics"]
        th.testing.assert_close(a, b)

    def test_state_dict_round_trip(self, make_world_model, transitions):
        loss = EnsembleModelLoss(make_world_model())
        td = transitions()
        loss(td)  # fits the normalisers on first call
        other = EnsembleModelLoss(make_world_model())
        other.load_state_dict(loss.state_dict())
        assert other.world_model.normalizers_fitted
        th.manual_seed(2)
        expected = loss(td)
        th.manual_seed(2)
        got = other(td)
        for key in expected.keys(True, True):
            th.testing.assert_close(got[key], expected[key])

    def test_normalizers_fitted_on_first_call_only(self, make_world_model, transitions):
        wm = make_world_model()
        loss = EnsembleModelLoss(wm)
        td = transitions()
        assert not wm.normalizers_fitted
        loss(td)
        assert wm.normalizers_fitted
        mean = wm.ensemble.input_normalizer.mean.clone()
        th.testing.assert_close(mean[:3], td["observation"].mean(0))
        loss(transitions())
        th.testing.assert_close(wm.ensemble.input_normalizer.mean, mean)
        loss.fit_normalizers(td := transitions(batch_size=(64,)))
        th.testing.assert_close(wm.ensemble.input_normalizer.mean[:3], td["observation"].mean(0))
        th.testing.assert_close(wm.reward_model.input_normalizer.mean[:3], td["observation"].mean(0))

    @pytest.mark.parametrize("key", ["observation", ("next", "observation"), ("next", "reward"), "action"])
    @pytest.mark.parametrize("bad", [float("nan"), float("inf")])
    def test_non_finite_batch_raises(self, make_world_model, transitions, key, bad):
        wm = make_world_model()
        loss = EnsembleModelLoss(wm)
        before = {k: v.clone() for k, v in wm.state_dict().items()}
        td = transitions()
        td[key][3, 0] = bad
        with pytest.raises(ValueError, match="NaN or inf"):
            loss(td)
        with pytest.raises(ValueError, match="NaN or inf"):
            loss.fit_normalizers(td)
        for k, v in wm.state_dict().items():
            th.testing.assert_close(v, before[k])
        assert not wm.normalizers_fitted

    def test_known_reward_has_no_reward_loss(self, make_world_model, transitions):
        wm = make_world_model(reward=lambda s, a, s2: -s.square().sum(-1))
        loss = EnsembleModelLoss(wm)
        assert loss.out_keys == ["loss_dynamics", "dynamics_nll"]
        td = transitions()
        td["next", "reward"][0] = float("nan")  # not read when the reward is known
        assert set(loss(td).keys()) == {"loss_dynamics", "dynamics_nll"}

    def test_training_fits_the_data(self, make_world_model, transitions):
        wm = make_world_model(hidden=(32,))
        loss = EnsembleModelLoss(wm)
        td = transitions(batch_size=(128,))
        # A learnable system: the delta is a smooth function of (s, a), the reward a sum of the state.
        td["next", "observation"] = td["observation"] + td["action"] * th.tanh(td["observation"])
        td["next", "reward"] = td["observation"].sum(-1, keepdim=True)
        loss.fit_normalizers(td)
        optim = th.optim.Adam(loss.parameters(), lr=3e-3)
        first = None
        for _ in range(150):
            out = loss(td)
            first = out.detach() if first is None else first
            optim.zero_grad()
            (out["loss_dynamics"] + out["loss_reward"]).backward()
            optim.step()
        assert out["dynamics_nll"] < first["dynamics_nll"] - 0.5
        assert out["loss_reward"] < 0.2 * first["loss_reward"]

    def test_reward_normalizer_fitted_to_the_rewards(self, make_world_model, transitions):
        wm = make_world_model()
        td = transitions(batch_size=(64,))
        td["next", "reward"] = 1000.0 + 175.0 * td["next", "reward"]
        EnsembleModelLoss(wm).fit_normalizers(td)
        rewards = td["next", "reward"][:, 0]
        th.testing.assert_close(wm.reward_model.reward_normalizer.mean, rewards.mean(0, keepdim=True))
        th.testing.assert_close(
            wm.reward_model.reward_normalizer.std, rewards.std(0, keepdim=True), rtol=1e-2, atol=0
        )
        with pytest.raises(ValueError, match="pass the rewards"):
            wm.fit_normalizers(td["observation"], td["action"], td["next", "observation"])

    def test_learns_a_reward_far_from_unit_scale(self, make_world_model, transitions):
        # Rewards around 1000 with std ~175: the target normaliser must carry the scale (with mean 0 and
        # std 1 left in place, 1000 Adam steps leave an RMSE of ~200), as aif_core.fit_reward's does.
        wm = make_world_model(hidden=(64, 64), ensemble_size=2)
        loss = EnsembleModelLoss(wm)

        def data(n):
            td = transitions(batch_size=(n,))
            obs, act = td["observation"], td["action"]
            td["next", "reward"] = 1000.0 + 200.0 * (th.sin(obs[:, :1]) + obs[:, 1:2] * act)
            return td

        train, test = data(2048), data(512)
        loss.fit_normalizers(train)
        optim = th.optim.Adam(loss.world_model.reward_model.parameters(), lr=1e-3)
        for _ in range(1000):
            batch = train[th.randint(0, 2048, (128,))]
            optim.zero_grad()
            loss(batch)["loss_reward"].backward()
            optim.step()
        with th.no_grad():
            predicted = wm.core_reward_fn(test["observation"], wm.scale_action(test["action"]), None)
        target = test["next", "reward"][:, 0]
        rmse = (predicted - target).square().mean().sqrt().item()
        assert target.std() > 150.0
        assert rmse < 0.1 * target.std().item(), rmse
