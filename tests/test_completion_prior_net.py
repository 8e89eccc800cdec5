"""The prior-correcting texture generator (issue 11): zero-initialised it returns the structural
prior exactly, its preset trains end to end, the shipped texture weights seed it and still load
as before, its priors are cached, and guided's optional hook uses it."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from diffav.completion.model import Completer, StageModel, shipped_models_dir
from diffav.completion.prior_generator import (
    GLOBAL_BLOCKS,
    PriorGeneratorConfig,
    PriorResidualGenerator,
    init_from_generator,
)
from diffav.completion.stages import SPECS, texture_input, texture_prior_input
from diffav.completion.training import load_stage_data, train_stage
from diffav.nn.generator import GeneratorConfig, ResnetGenerator

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "train"))
from configs import PRESETS  # noqa: E402


def _tiny_cfg(block: str) -> PriorGeneratorConfig:
    return PriorGeneratorConfig(14, 3, width=4, n_down=2, n_res=1, global_block=block)


@pytest.mark.parametrize("block", GLOBAL_BLOCKS)
def test_zero_initialised_generator_returns_the_prior_exactly(block):
    torch.manual_seed(0)
    g = PriorResidualGenerator(_tiny_cfg(block))
    x = torch.rand(2, 14, 32, 32)
    with torch.no_grad():
        y = g(x)
    assert torch.equal(y, x[:, 11:14])
    # ... and it can learn: once the head moves every trunk parameter gets a gradient (the global
    # block's inner layers only once its zero output projection has moved too)
    torch.nn.init.normal_(g.head[-1].weight, std=0.01)
    g(x).square().mean().backward()
    inner = [n for n, _ in g.named_parameters() if n.startswith("glob.") and not n.startswith("glob.proj")]
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for n, p in g.named_parameters() if n not in inner)


def test_global_blocks_see_the_whole_map():
    from diffav.completion.prior_generator import BottleneckAttention, ResidualSpectralBlock

    torch.manual_seed(0)
    for block in (BottleneckAttention(8, 2), ResidualSpectralBlock(8)):
        torch.nn.init.normal_(block.proj.weight)
        x = torch.zeros(1, 8, 8, 8, requires_grad=True)
        x2 = x + torch.randn(1, 8, 8, 8) * 0.1
        block(x2)[0, :, 0, 0].sum().backward()
        assert x.grad[0, :, 7, 7].abs().sum() > 0  # the far corner reaches texel (0, 0)


def test_config_errors():
    with pytest.raises(ValueError, match="global_block"):
        PriorGeneratorConfig(14, 3, global_block="lstm")
    with pytest.raises(ValueError, match="residual"):
        PriorGeneratorConfig(14, 3, out_activation="sigmoid")
    with pytest.raises(ValueError, match="prior"):
        PriorGeneratorConfig(12, 3, prior_channel=11)


def test_prior_preset_trains_two_steps_and_its_file_loads(completion_data, ctx64, tmp_path):
    cfg = PRESETS["texture-prior-tiny"]
    assert cfg.stage == "texture_prior" and cfg.prior_segmentation == "gt"
    s = train_stage(cfg, completion_data, tmp_path, progress=False)
    assert s["steps"] == 2 and all(np.isfinite(v) for v in s["losses"].values())
    assert (tmp_path / "texture_prior.priors.safetensors").is_file()
    m = StageModel.load(tmp_path / "texture_prior.safetensors", "texture_prior")
    assert isinstance(m.generator, PriorResidualGenerator) and m.generator.cfg.global_block == cfg.global_block
    # resumed: the same command continues from the checkpoint (and reads the cached priors)
    s2 = train_stage(replace(cfg, steps=3), completion_data, tmp_path, progress=False)
    assert s2["steps"] == 3


def test_priors_are_cached_and_match_a_fresh_computation(completion_data, ctx64, tmp_path):
    from diffav.completion.prior_texture import compute_priors

    a = load_stage_data(completion_data, "texture_prior", False, prior_cache=tmp_path / "p.safetensors", prior_segmentation="gt")
    assert set(a) == {"partial_texture", "visibility", "gt_texture", "prior"}
    b = load_stage_data(completion_data, "texture_prior", False, prior_cache=tmp_path / "p.safetensors", prior_segmentation="gt")
    assert torch.equal(a["prior"], b["prior"])
    raw = load_stage_data(completion_data, "texture", False)
    raw["gt_segmentation"] = load_stage_data(completion_data, "segmentation", False)["gt_segmentation"]
    fresh = compute_priors(raw, ctx64, "gt", progress=False)
    assert torch.equal(fresh, a["prior"])
    # seen layout texels keep their colours
    vis = (a["visibility"][:, 0] > 0.5) & torch.from_numpy(ctx64.layout)
    assert torch.allclose(a["prior"].float().permute(0, 2, 3, 1)[vis], a["partial_texture"].float().permute(0, 2, 3, 1)[vis], atol=1e-3)


def test_network_labels_at_another_resolution_is_one_clear_error(completion_data, tmp_path):
    from diffav.errors import InputError

    with pytest.raises(InputError, match="prior_segmentation=gt"):
        load_stage_data(completion_data, "texture_prior", False, prior_segmentation="network")


def test_shipped_texture_weights_load_as_before_and_seed_the_prior_generator():
    shipped = shipped_models_dir() / "texture.safetensors"
    m = StageModel.load(shipped, "texture")
    assert type(m.generator) is ResnetGenerator and type(m.generator.cfg) is GeneratorConfig
    assert m.generator.cfg.in_channels == SPECS["texture"].in_channels
    Completer.load()  # the three shipped stages, as before
    cfg = replace(PRESETS["texture-prior"]).generator_config()
    g = PriorResidualGenerator(cfg)
    counts = init_from_generator(g, m.generator.state_dict())
    assert counts["padded"] == 1 and counts["copied"] > 30
    old, new = m.generator.stem[1].weight, g.stem[1].weight
    assert torch.equal(new[:, :11], old) and not new[:, 11:].any()
    assert not g.head[-1].weight.any()


def test_prior_network_texture_and_the_guided_hook(ctx64, tmp_path, monkeypatch):
    from diffav.completion.guided import (
        GuideConfig,
        guided_completion,
        prior_network_completion,
    )
    from diffav.completion.prior_texture import (
        PRIOR_FILE,
        load_prior_model,
        prior_network_texture,
    )

    torch.manual_seed(0)
    gen = PriorResidualGenerator(_tiny_cfg("attention"))
    StageModel("texture_prior", 64, gen, {}).save(tmp_path / PRIOR_FILE)
    model = load_prior_model(tmp_path)
    rng = np.random.default_rng(0)
    part = rng.random((64, 64, 3)).astype(np.float32)
    seen = np.zeros((64, 64), bool)
    seen[:, :30] = True
    labels = np.where(ctx64.layout, 1 + np.broadcast_to(np.arange(64)[None, :] // 32, (64, 64)), 0)
    tex, prior = prior_network_texture(model, part, seen, labels, ctx64)
    x = texture_prior_input(torch.from_numpy(part).permute(2, 0, 1)[None], torch.from_numpy(seen.astype(np.float32))[None, None],
                            torch.from_numpy(prior).permute(2, 0, 1)[None], ctx64)
    assert x.shape[1] == 14 and torch.equal(x[:, :11], texture_input(torch.from_numpy(part).permute(2, 0, 1)[None],
                                                                     torch.from_numpy(seen.astype(np.float32))[None, None], ctx64))
    np.testing.assert_allclose(tex[ctx64.layout], prior[ctx64.layout], atol=1e-6)  # zero init: the prior

    # the hook: nothing without the file, the network's texture with it
    guided = np.full((64, 64, 3), 0.3, np.float32)
    table = np.ones((ctx64.num_labels, 3), np.float32)
    same = prior_network_completion(guided, labels, table, part, seen, ctx64, GuideConfig(), folder=tmp_path / "none")
    assert same[0] is guided
    # the holds off: the generator's own unseen texels (zero init: the prior)
    out, lab, gains = prior_network_completion(guided, labels, table, part, seen, ctx64, GuideConfig(max_delta_e=0, hold_spread=False), folder=tmp_path)
    unseen = ctx64.layout & ~seen
    np.testing.assert_allclose(out[unseen], prior[unseen], atol=1e-6)
    assert gains.shape == table.shape
    # off by default; the environment switch turns it on
    monkeypatch.delenv("DIFFAV_GUIDED_PRIOR_NETWORK", raising=False)
    assert GuideConfig().prior_network is False
    monkeypatch.setenv("DIFFAV_GUIDED_PRIOR_NETWORK", "1")
    assert GuideConfig().prior_network is True
    monkeypatch.setenv("DIFFAV_MODELS_DIR", str(tmp_path))
    net_lab = labels.copy()
    t1, s1, _ = guided_completion(guided, net_lab, part, labels, seen, ctx64, GuideConfig())
    t0, s0, _ = guided_completion(guided, net_lab, part, labels, seen, ctx64, GuideConfig(prior_network=False))
    assert np.array_equal(s1, s0) and not np.allclose(t1, t0)


def test_an_exported_generator_seeds_a_new_run_whole(completion_data, tmp_path):
    # the committed fp16 file is what a later run continues from (init_from), head included
    cfg = PRESETS["texture-prior-tiny"]
    train_stage(replace(cfg, lr=1e-2), completion_data, tmp_path / "a", progress=False)
    exported = StageModel.load(tmp_path / "a" / "texture_prior.safetensors", "texture_prior").generator
    assert exported.head[-1].weight.any()
    s = train_stage(replace(cfg, steps=0, init_from=str(tmp_path / "a" / "texture_prior.safetensors")), completion_data,
                    tmp_path / "b", progress=False)
    assert s["steps"] == 0
    again = StageModel.load(tmp_path / "b" / "texture_prior.safetensors", "texture_prior").generator
    for (n, a), b in zip(exported.state_dict().items(), again.state_dict().values()):
        assert torch.equal(a, b), n


def test_the_committed_prior_generator_loads_and_guided_leaves_it_off_by_default(monkeypatch):
    from diffav.completion.guided import GuideConfig
    from diffav.completion.prior_texture import load_prior_model

    m = load_prior_model()
    if m is None:
        pytest.skip("no texture_prior.safetensors among the shipped models")
    assert m.stage == "texture_prior" and m.uv_res == 128 and isinstance(m.generator, PriorResidualGenerator)
    monkeypatch.delenv("DIFFAV_GUIDED_PRIOR_NETWORK", raising=False)
    assert not GuideConfig().prior_network
