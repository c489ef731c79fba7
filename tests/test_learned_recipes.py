"""Every learned method has the same shape: a package with its network, loss and recipe,
trained by the shared loop, saved and rebuilt through one checkpoint format."""

from importlib import import_module

import pytest
import torch

from mbesreg.learned.checkpoint import LEARNED_PACKAGES, save_checkpoint
from mbesreg.learned.train import RECIPES, TRAIN_DEFAULTS, Trainer, default_params, recipe
from mbesreg.learned.weights import load_model
from mbesreg.zoo import check_profile

REQUIRED = {"epochs", "batch_size", "max_pairs_per_epoch", "max_points", "max_val_pairs"}


def test_recipes_and_checkpoint_packages_are_the_same_methods():
    assert set(RECIPES) == set(LEARNED_PACKAGES)
    assert list(TRAIN_DEFAULTS) == list(RECIPES)


@pytest.mark.parametrize("method", sorted(RECIPES))
def test_recipe_shape(method):
    mod = recipe(method)
    assert issubclass(mod.TRAINER, Trainer)
    assert mod.TRAINER.method == method
    assert TRAIN_DEFAULTS[method] is mod.DEFAULTS
    assert {"common", "tiny", "cpu", "full"} <= set(mod.DEFAULTS)
    for profile in ("tiny", "cpu", "full"):
        p = default_params(method, profile)
        assert p["profile"] == profile
        assert REQUIRED <= set(p), f"{method} {profile} lacks {REQUIRED - set(p)}"
        assert p["epochs"] >= 1 and p["batch_size"] >= 1


def test_unknown_method_and_profile():
    with pytest.raises(ValueError, match="unknown learned method 'nope'"):
        recipe("nope")
    with pytest.raises(ValueError, match="unknown profile 'huge'"):
        default_params("fcgf", "huge")


def _tiny(method):
    package = import_module(f"mbesreg.learned.{method}")
    torch.manual_seed(0)
    return getattr(package, f"build_{method}")("tiny")


@pytest.mark.parametrize("method", sorted(LEARNED_PACKAGES))
def test_checkpoint_round_trip_and_profile(method, tmp_path):
    model = _tiny(method)
    path = save_checkpoint(tmp_path / "m.pt", model)
    back = load_model(path)
    assert back.method == method and back.profile == "tiny"
    a, b = model.state_dict(), back.state_dict()
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    check_profile(back, "tiny", path)  # the tiny architecture: no error


@pytest.mark.parametrize("method", sorted(LEARNED_PACKAGES))
def test_weights_of_another_architecture_name_the_file(method, tmp_path):
    model = _tiny(method)
    payload = torch.load(save_checkpoint(tmp_path / "m.pt", model), weights_only=True)
    key = next(k for k, v in payload["model_state"].items() if v.dim() >= 1 and v.numel() > 1)
    payload["model_state"][key] = torch.zeros(payload["model_state"][key].numel() + 1)
    bad = tmp_path / "bad.pt"
    torch.save(payload, bad)
    with pytest.raises(ValueError, match=rf"bad\.pt: weights do not fit the {method}"):
        load_model(bad)
