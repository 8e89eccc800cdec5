"""The learned completion (issue 26): prior + residual with Fast Fourier Convolution blocks.
Untrained it returns the structural prior exactly; gradients reach every layer; the FFC blocks
carry a change on one side of the UV map to the other (plain 3x3 blocks do not); the prior says
where each colour came from; the preset trains two steps on CPU, resumes, and its file loads."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from diffav.completion.residual_generator import ResidualGenerator, ResidualGeneratorConfig
from diffav.completion.stages import SPECS, residual_input
from diffav.nn.colour_loss import delta_e_loss
from diffav.nn.ffc import FFC, FFCResBlock

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "train"))
from configs import PRESETS  # noqa: E402

C_IN = SPECS["texture_residual"].in_channels


def _cfg(**kw) -> ResidualGeneratorConfig:
    return ResidualGeneratorConfig(C_IN, 3, **{"width": 4, "n_down": 2, "n_res": 1, **kw})


def test_untrained_model_returns_the_prior_exactly():
    torch.manual_seed(0)
    g = ResidualGenerator(_cfg())
    x = torch.rand(2, C_IN, 32, 32)
    with torch.no_grad():
        y = g(x)
    assert y.shape == (2, 3, 32, 32)
    assert torch.equal(y, x[:, 4:7])  # the prior's channels, bit for bit


def test_gradients_reach_every_layer():
    torch.manual_seed(0)
    g = ResidualGenerator(_cfg(n_res=2))
    # With the zero head only the head gets a gradient; once it has moved, everything does.
    torch.nn.init.normal_(g.head[-1].weight, std=0.05)
    x = torch.rand(2, C_IN, 32, 32)
    target = torch.rand(2, 3, 32, 32)
    (g(x) - target).abs().mean().backward()
    missing = [n for n, p in g.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all() or p.grad.abs().sum() == 0]
    assert not missing, missing
    assert any(isinstance(m, FFCResBlock) for m in g.res)


def _reach(res_blocks: str) -> float:
    """How much the output's right edge moves when the input's left edge changes (no
    normalisation: instance norm's statistics would couple every texel by themselves)."""
    torch.manual_seed(1)
    g = ResidualGenerator(_cfg(res_blocks=res_blocks, norm="none", n_down=2, n_res=2)).eval()
    torch.nn.init.normal_(g.head[-1].weight, std=0.1)
    x = torch.rand(1, C_IN, 64, 64)
    x2 = x.clone()
    x2[:, :, :, :4] += 0.5
    with torch.no_grad():
        d = (g(x2) - g(x))[..., -4:].abs().max()
    return float(d)


def test_ffc_reaches_across_the_uv_map_and_plain_convolutions_do_not():
    # 3x3 blocks at a quarter resolution see about 60 texels: column 0..3 cannot reach 60..63.
    assert _reach("conv") == 0.0
    assert _reach("ffc") > 1e-4


def test_ffc_block_shapes_and_errors():
    x = torch.rand(2, 8, 6, 10)
    assert FFC(8, 0.5)(x).shape == x.shape
    assert FFCResBlock(8, 0.25, "none")(x).shape == x.shape
    with pytest.raises(ValueError, match="ratio_global"):
        FFC(8, 1.0)
    with pytest.raises(ValueError, match="res_blocks"):
        _cfg(res_blocks="lstm")


def test_delta_e_loss_is_zero_on_equal_colours_with_finite_gradients():
    t = torch.rand(1, 3, 5, 5, dtype=torch.float64)
    p = t.clone().requires_grad_(True)
    loss = delta_e_loss(p, t)
    loss.backward()
    assert float(loss.detach()) == 0.0 and torch.isfinite(p.grad).all()
    grey = torch.full((1, 3, 2, 2), 0.5, dtype=torch.float64)
    assert float(delta_e_loss(grey * 0 + torch.tensor([0.6, 0.4, 0.4], dtype=torch.float64).reshape(1, 3, 1, 1), grey)) > 5
    mask = torch.zeros(1, 1, 5, 5)
    assert float(delta_e_loss(torch.zeros_like(t), t, mask)) == 0.0


def test_prior_source_map(ctx64):
    from diffav.completion.prior import PRIOR_SOURCES, structural_prior

    r = ctx64.resolution
    lay = ctx64.layout
    rng = np.random.default_rng(0)
    tex = rng.random((r, r, 3)).astype(np.float32)
    labels = np.where(lay, 4, 0)  # one garment everywhere
    seen = lay & (np.arange(r)[None, :] > r // 2)
    plain = structural_prior(tex, seen, labels, ctx64.mirror, lay)
    out, src = structural_prior(tex, seen, labels, ctx64.mirror, lay, return_source=True)
    assert np.array_equal(out, plain) and src.shape == (r, r) and src.dtype == np.int8
    names = np.array(PRIOR_SOURCES)[src]
    assert (names[~lay] == "off").all() and (names[seen] == "seen").all()
    assert (names[lay & ~seen] != "seen").all() and (names[lay & ~seen] != "off").all()
    # a mirror copy is the mirror's colour; a label nobody saw is grey
    m = names == "mirror"
    assert m.any()
    labels2 = labels.copy()
    labels2[lay & ~seen] = 5  # the unseen texels are another garment, never seen
    _, src2 = structural_prior(tex, seen, labels2, ctx64.mirror, lay, return_source=True)
    assert (np.array(PRIOR_SOURCES)[src2][lay & ~seen] == "grey").all()


def test_residual_input_channels(ctx64):
    r = ctx64.resolution
    tex, vis, prior = torch.rand(2, 3, r, r), (torch.rand(2, 1, r, r) > 0.5).float(), torch.rand(2, 3, r, r)
    lab = torch.randint(0, 7, (2, r, r))
    src = torch.randint(0, 6, (2, r, r))
    x = residual_input(tex, vis, prior, lab, src, ctx64)
    assert x.shape == (2, C_IN, r, r)
    assert torch.equal(x[:, 4:7], prior)
    assert torch.equal(x[:, 7:13].sum(1), (lab > 0).float())  # one-hot over skin..shoes
    assert torch.equal(x[:, 13:18].sum(1), (src > 0).float())
    assert torch.equal(x[:, 7 + 3], (lab == 4).float())  # upper


def test_preset_trains_two_steps_resumes_and_loads(completion_data, ctx64, tmp_path):
    from diffav.completion.model import StageModel
    from diffav.completion.residual import learned_texture
    from diffav.completion.training import train_stage

    cfg = PRESETS["texture-residual-tiny"]
    assert cfg.stage == "texture_residual" and cfg.weights.delta_e > 0 and cfg.weights.gan > 0
    s = train_stage(cfg, completion_data, tmp_path, progress=False)
    assert s["steps"] == 2 and all(np.isfinite(v) for v in s["losses"].values())
    assert {"l1", "dssim", "delta_e", "gan", "critic"} <= set(s["losses"])
    assert (tmp_path / "texture_residual.priors.safetensors").is_file()
    m = StageModel.load(tmp_path / "texture_residual.safetensors", "texture_residual")
    assert isinstance(m.generator, ResidualGenerator) and m.generator.cfg.res_blocks == "ffc"
    s2 = train_stage(replace(cfg, steps=3), completion_data, tmp_path, progress=False)
    assert s2["steps"] == 3
    # inference on one subject: a texture in [0, 1], the seen texels' prior is the photo's colour
    r = ctx64.resolution
    rng = np.random.default_rng(0)
    part = rng.random((r, r, 3)).astype(np.float32)
    seen = ctx64.layout & (rng.random((r, r)) > 0.5)
    tex, prior, src = learned_texture(m, part, seen, np.where(ctx64.layout, 4, 0), ctx64)
    assert tex.shape == (r, r, 3) and 0 <= tex.min() and tex.max() <= 1
    assert np.allclose(prior[seen], part[seen])


def test_diffav_train_takes_the_preset():
    from diffav.cli.train_cmd import stage_presets

    assert {"texture-residual", "texture-residual-tiny", "texture-residual-gpu"} <= set(stage_presets())
    assert PRESETS["texture-residual-gpu"].width > PRESETS["texture-residual"].width


def test_completion_learned_in_the_photo_job(tiny_models, ctx64, tmp_path, monkeypatch):
    import shutil
    from types import SimpleNamespace

    from diffav.completion.model import Completer, StageModel
    from diffav.completion.residual import RESIDUAL_FILE
    from diffav.errors import InputError
    from diffav.photo.pipeline import PhotoAvatarConfig, complete_maps

    folder = tmp_path / "models"
    shutil.copytree(tiny_models, folder)
    monkeypatch.setenv("DIFFAV_MODELS_DIR", str(folder))
    completer = Completer.load(folder, ctx=ctx64)
    r = ctx64.resolution
    rng = np.random.default_rng(0)
    seen = ctx64.layout & (rng.random((r, r)) > 0.5)
    partial = SimpleNamespace(texture=rng.random((r, r, 3)).astype(np.float32), visibility=seen,
                              segmentation=np.where(seen, 4, 0).astype(np.int64))
    with pytest.raises(InputError, match="completion learned needs"):
        complete_maps(completer, partial, "learned")
    torch.manual_seed(0)
    StageModel("texture_residual", r, ResidualGenerator(_cfg()), {}).save(folder / RESIDUAL_FILE)
    out = complete_maps(completer, partial, "learned")
    assert out.texture.shape == (3, r, r) and out.displacement.shape == (3, r, r)
    # untrained, it is the structural prior on the networks' labels with the seen labels kept
    from diffav.completion.prior_texture import seen_labels
    from diffav.completion.residual import residual_maps

    tex, vis = torch.from_numpy(partial.texture).permute(2, 0, 1), torch.from_numpy(seen.astype(np.float32))
    net = completer.complete(tex, vis, torch.from_numpy(partial.segmentation), displacement=False)
    labels = seen_labels(net.segmentation.numpy(), partial.segmentation, seen, ctx64.layout)
    prior, _ = residual_maps(partial.texture, seen, labels, ctx64)
    assert np.array_equal(out.segmentation.numpy(), labels)
    lay = ctx64.layout
    # (the seen texels are the photo's times a gain of 1: the untrained output there is the photo)
    assert np.abs(out.texture.permute(1, 2, 0).numpy()[lay] - prior[lay]).max() < 1e-4
    assert out.photo_gain.shape == (ctx64.num_labels, 3) and np.allclose(out.photo_gain[4], 1.0, atol=1e-3)
    PhotoAvatarConfig(photo="x.png", out=str(tmp_path / "o"), completion="learned").validate()
    with pytest.raises(InputError, match="--completion must be one of"):
        PhotoAvatarConfig(photo="x.png", out=str(tmp_path / "o"), completion="learnt").validate()


def test_a_committed_export_continues_and_its_steps_add_up(completion_data, tmp_path):
    import json

    from diffav.completion.model import StageModel
    from diffav.completion.training import train_stage

    cfg = replace(PRESETS["texture-residual-tiny"], weights=replace(PRESETS["texture-residual-tiny"].weights, gan=0.0))
    train_stage(cfg, completion_data, tmp_path / "a", progress=False)
    first = tmp_path / "a" / "texture_residual.safetensors"
    assert StageModel.load(first).meta["total_steps"] == 2
    # a later session: no optimiser state, only the committed fp16 generator
    s = train_stage(replace(cfg, init_from=str(first), steps=3), completion_data, tmp_path / "b", progress=False)
    m = StageModel.load(tmp_path / "b" / "texture_residual.safetensors")
    assert s["steps"] == 3 and m.meta["steps"] == 3 and m.meta["total_steps"] == 5
    # ... and resuming that run keeps the count
    train_stage(replace(cfg, init_from=str(first), steps=4), completion_data, tmp_path / "b", progress=False)
    assert StageModel.load(tmp_path / "b" / "texture_residual.safetensors").meta["total_steps"] == 6
    assert json.loads((tmp_path / "b" / "texture_residual.train.json").read_text())["steps"] == 4
