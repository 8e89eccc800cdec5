"""The completion stages: 3D mirror maps, stage inputs and outputs, model files, and training
(presets, resume, bad checkpoints, overfitting, torchrun data parallelism)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from diffav.completion.model import Completer, StageModel
from diffav.completion.stages import (
    SPECS,
    STAGES,
    colors_to_labels,
    displacement_input,
    labels_to_colors,
    segmentation_input,
    texture_input,
)
from diffav.completion.training import (
    LossWeights,
    TrainConfig,
    load_stage_data,
    train_stage,
)
from diffav.errors import InputError
from diffav.nn import CriticConfig, PatchCritic, gradient_penalty, l1_loss
from diffav.uv.mirror import mirror_fill, texel_positions

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "train"))
from configs import PRESETS

# ----------------------------------------------------------------------------------- mirror maps

def test_mirror_maps_reflect_in_3d(ctx64, body):
    rest = body().rest_vertices[0].detach().numpy()
    pos, layout = texel_positions(rest, body.faces.numpy(), body.uv.numpy(), body.uv_faces.numpy(), 64)
    p = pos.reshape(-1, 3)
    flat = np.flatnonzero(layout)
    m = ctx64.mirror
    lr = m.index[1, flat]
    # left/right: the mirror of a texel left of the midline is right of it, at the same height
    far = np.abs(p[flat, 0]) > 0.03
    assert np.mean(np.sign(p[flat[far], 0]) != np.sign(p[lr[far], 0])) > 0.97
    assert np.median(np.abs(p[flat, 1] - p[lr, 1])) < 0.01
    # front/back: most mirrors are within 4 cm of the reflection, and twice is (nearly) home
    assert np.mean(m.distance[0, flat] < 0.04) > 0.85
    back = m.index[0, m.index[0, flat]]
    assert np.median(np.linalg.norm(p[back] - p[flat], axis=1)) < 0.02


def test_mirror_fill_restores_a_symmetric_pattern(ctx64, body):
    rest = body().rest_vertices[0].detach().numpy()
    pos, layout = texel_positions(rest, body.faces.numpy(), body.uv.numpy(), body.uv_faces.numpy(), 64)
    # a pattern symmetric under both reflections: depends on height and |x| only
    pattern = np.stack([np.cos(20 * pos[..., 1]), np.abs(pos[..., 0]) * 3, np.full(pos.shape[:2], 0.5)]).astype(np.float32)
    pattern = torch.from_numpy(pattern * layout)
    layout = layout.copy()
    front = torch.from_numpy((pos[..., 2] > np.median(pos[layout][:, 2])) & (pos[..., 0] > 0) & layout)[None].float()
    filled, fvis = mirror_fill(pattern * front, front, ctx64.mirror)
    got = (fvis[0] > 0.5) & torch.from_numpy(layout) & (front[0] < 0.5)
    # the other three quadrants are mostly filled (not all: mirrors further than 4 cm are not used)
    assert got.float().sum() > 1.8 * front.sum()
    err = (filled - pattern).abs().amax(0)[got]
    assert float(err.median()) < 0.05
    # observed texels never change
    assert torch.equal(filled[:, front[0] > 0.5], pattern[:, front[0] > 0.5])


def test_mirror_fill_rejects_other_resolution(ctx64):
    with pytest.raises(ValueError, match="mirror maps are 64x64"):
        mirror_fill(torch.zeros(3, 32, 32), torch.zeros(1, 32, 32), ctx64.mirror)


# ----------------------------------------------------------------------------------- stage tensors

def test_label_colours_round_trip(ctx64):
    g = torch.Generator().manual_seed(0)
    lab = torch.randint(1, ctx64.num_labels, (2, 64, 64), generator=g) * torch.from_numpy(ctx64.layout)
    col = labels_to_colors(lab, ctx64.palette)
    noisy = (col + 0.04 * torch.randn(col.shape, generator=g)).clamp(0, 1)
    back = colors_to_labels(noisy, ctx64.palette, ctx64.layout)
    assert torch.equal(back, lab)
    assert int(back[:, ~torch.from_numpy(ctx64.layout)].max()) == 0


def test_stage_inputs_have_the_spec_channels(ctx64):
    tex = torch.rand(2, 3, 64, 64)
    vis = (torch.rand(2, 1, 64, 64) > 0.5).float()
    seg = torch.randint(0, ctx64.num_labels, (2, 64, 64))
    assert texture_input(tex, vis, ctx64).shape == (2, SPECS["texture"].in_channels, 64, 64)
    assert segmentation_input(seg, vis, ctx64).shape == (2, SPECS["segmentation"].in_channels, 64, 64)
    assert displacement_input(seg, ctx64).shape == (2, SPECS["displacement"].in_channels, 64, 64)


@pytest.mark.parametrize("bad, match", [
    (lambda c: texture_input(torch.rand(4, 64, 64), torch.ones(64, 64), c), "4 channels, expected 3"),
    (lambda c: texture_input(torch.rand(3, 32, 32), torch.ones(32, 32), c), "32x32 but the model works at 64x64"),
    (lambda c: segmentation_input(torch.full((64, 64), 9), torch.ones(64, 64), c), "label 9"),
    (lambda c: displacement_input(torch.zeros(3, 64, 64, 2), c), "segmentation must be"),
])
def test_stage_inputs_reject_bad_maps(ctx64, bad, match):
    with pytest.raises(InputError, match=match):
        bad(ctx64)


# ----------------------------------------------------------------------------------- model files

def test_model_file_round_trip_and_errors(tmp_path, tiny_models, ctx64):
    m = StageModel.load(tiny_models / "texture.safetensors", "texture")
    x = texture_input(torch.rand(1, 3, 64, 64), torch.ones(1, 1, 64, 64), ctx64)
    m.save(tmp_path / "t.safetensors")
    again = StageModel.load(tmp_path / "t.safetensors")
    assert torch.allclose(m.run(x), again.run(x), atol=1e-6)
    with pytest.raises(InputError, match="this is a texture model, but the segmentation stage"):
        StageModel.load(tiny_models / "texture.safetensors", "segmentation")
    data = (tiny_models / "texture.safetensors").read_bytes()
    (tmp_path / "cut.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated or corrupt"):
        StageModel.load(tmp_path / "cut.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(InputError, match="cut.safetensors|junk.safetensors"):
        StageModel.load(tmp_path / "junk.safetensors")
    with pytest.raises(InputError, match="model file not found"):
        StageModel.load(tmp_path / "none.safetensors")


def test_completer_chains_three_stages(tiny_models, ctx64):
    c = Completer.load(tiny_models)
    out = c.complete(torch.rand(3, 64, 64), torch.ones(64, 64), torch.ones(64, 64, dtype=torch.long))
    assert out.texture.shape == (3, 64, 64) and out.segmentation.shape == (64, 64)
    assert out.displacement.shape == (3, 64, 64)
    lay = torch.from_numpy(ctx64.layout)
    assert int(out.segmentation[~lay].max()) == 0 and int(out.segmentation[lay].min()) >= 1
    assert float(out.displacement[:, ~lay].abs().max()) == 0.0
    with pytest.raises(InputError, match="visibility is 32x32"):
        c.complete(torch.rand(3, 64, 64), torch.ones(32, 32), torch.ones(64, 64, dtype=torch.long))


def test_completer_folder_errors(tmp_path, tiny_models):
    with pytest.raises(InputError, match="model folder not found"):
        Completer.load(tmp_path / "nope")
    part = tmp_path / "part"
    part.mkdir()
    shutil.copy(tiny_models / "texture.safetensors", part)
    with pytest.raises(InputError, match="no model for stage"):
        Completer.load(part)
    swapped = tmp_path / "swapped"
    swapped.mkdir()
    for s in STAGES:
        shutil.copy(tiny_models / "texture.safetensors", swapped / f"{s}.safetensors")
    with pytest.raises(InputError, match="texture model, but the segmentation stage"):
        Completer.load(swapped)


# ----------------------------------------------------------------------------------- losses

def test_loss_gradients():
    torch.manual_seed(0)
    x = torch.rand(1, 2, 6, 6, dtype=torch.float64, requires_grad=True)
    y = torch.rand(1, 2, 6, 6, dtype=torch.float64)
    m = (torch.rand(1, 1, 6, 6) > 0.3).double()
    assert torch.autograd.gradcheck(lambda a: l1_loss(a, y, m), (x,))
    critic = PatchCritic(CriticConfig(1, 2, width=4, n_layers=1)).double()
    cond = torch.rand(1, 1, 6, 6, dtype=torch.float64)
    fake = torch.rand(1, 2, 6, 6, dtype=torch.float64)
    alpha = torch.tensor([0.3], dtype=torch.float64)
    # the penalty's gradient w.r.t. the critic weights (what trains the critic) is correct
    w = next(critic.parameters())
    def gp_of(weight):
        with torch.no_grad():
            w.copy_(weight)
        return gradient_penalty(critic, cond, x.detach(), fake, alpha=alpha)
    g = torch.autograd.grad(gradient_penalty(critic, cond, x.detach(), fake, alpha=alpha), w)[0]
    eps, i = 1e-6, (0, 0, 0, 0)
    base = w.detach().clone()
    up, down = base.clone(), base.clone()
    up[i] += eps
    down[i] -= eps
    num = (gp_of(up) - gp_of(down)) / (2 * eps)
    with torch.no_grad():
        w.copy_(base)
    num, gi = float(num.detach()), float(g[i])
    assert abs(num - gi) < 1e-5 * max(1.0, abs(num))


# ----------------------------------------------------------------------------------- training

@pytest.mark.parametrize("name", ["texture-tiny", "segmentation-tiny", "displacement-tiny"])
def test_every_preset_trains_two_steps(name, completion_data, tmp_path):
    cfg = PRESETS[name]
    s = train_stage(cfg, completion_data, tmp_path, progress=False)
    assert s["steps"] == 2 and all(np.isfinite(v) for v in s["losses"].values())
    assert (tmp_path / f"{cfg.stage}.safetensors").is_file()
    assert (tmp_path / "checkpoints" / cfg.stage / "last.pt").is_file()
    assert any((tmp_path / "tb" / cfg.stage).iterdir())  # TensorBoard events
    assert json.loads((tmp_path / f"{cfg.stage}.train.json").read_text())["steps"] == 2
    StageModel.load(tmp_path / f"{cfg.stage}.safetensors", cfg.stage)


def _tensors(state, prefix=""):
    """{dotted name: tensor} of every tensor in a (nested) checkpoint entry."""
    if isinstance(state, torch.Tensor):
        return {prefix: state}
    items = state.items() if isinstance(state, dict) else enumerate(state) if isinstance(state, (list, tuple)) else ()
    return {k: v for key, sub in items for k, v in _tensors(sub, f"{prefix}.{key}").items()}


def test_resume_is_bit_identical_to_an_uninterrupted_run(completion_data, ctx64, tmp_path):
    # 10x the default lr, so that 3 Adam steps move every weight tensor by about 2e-3 or more
    # (nothing that float noise could hide); 2 critic updates per generator update, so the stop
    # falls between critic and generator steps that draw the gradient penalty's random mix; and
    # the perceptual term on (made-up VGG-19 weights), whose construction draws from torch's
    # generator too: before the RNG state was restored after it, the resumed run drew differently.
    from diffav.nn import vgg as vgg_mod

    g = torch.Generator().manual_seed(1)
    torch.save({k: torch.randn(s, generator=g) * 0.05 for k, s in vgg_mod.conv_shapes().items()}, tmp_path / "vgg19.pth")
    cfg = replace(PRESETS["texture-tiny"], lr=2e-3, n_critic=2, steps=6, vgg19=str(tmp_path / "vgg19.pth"), ckpt_every=100)
    data = load_stage_data(completion_data, "texture", progress=False)
    kw = {"dataset": data, "ctx": ctx64, "progress": False}
    ckpt = "checkpoints/texture/last.pt"
    train_stage(cfg, None, tmp_path / "a", **kw)  # 6 steps at once
    assert train_stage(replace(cfg, steps=3), None, tmp_path / "b", **kw)["steps"] == 3  # stopped at 3 ...
    stop = torch.load(tmp_path / "b" / ckpt, weights_only=True)
    assert train_stage(cfg, None, tmp_path / "b", **kw)["steps"] == 6  # ... and resumed to 6
    a, b = (torch.load(tmp_path / x / ckpt, weights_only=True) for x in "ab")
    assert a["step"] == b["step"] == 6
    for key in ("G", "D", "opt_g", "opt_d", "torch_rng"):
        ta, tb = _tensors(a[key]), _tensors(b[key])
        assert ta.keys() == tb.keys() and ta
        unequal = [k for k in ta if not torch.equal(ta[k], tb[k])]
        assert not unequal, (key, unequal[:5])
    # The equality means something: the 3 resumed steps moved every weight tensor by a clear margin
    # (measured: at least 2.3e-3 in each generator tensor, 7.2e-3 at most; 1.0e-2 to 1.8e-2 in the
    # critic's). A resume that did nothing, or restarted from scratch for the 3 remaining steps
    # (which ends where the stopped run did), would fail here as well as above.
    for net in ("G", "D"):
        moved = {k: float((a[net][k].float() - stop[net][k].float()).abs().max()) for k in a[net] if a[net][k].is_floating_point()}
        assert min(moved.values()) > 1e-3, (net, moved)


def test_bad_checkpoints(completion_data, tmp_path):
    data = load_stage_data(completion_data, "texture", progress=False)
    cfg = PRESETS["texture-tiny"]
    train_stage(cfg, None, tmp_path, dataset=data, progress=False)
    ck = tmp_path / "checkpoints" / "texture" / "last.pt"
    seg_ck = tmp_path / "checkpoints" / "segmentation" / "last.pt"
    seg_ck.parent.mkdir(parents=True)
    shutil.copy(ck, seg_ck)
    seg_data = load_stage_data(completion_data, "segmentation", progress=False)
    with pytest.raises(InputError, match="checkpoint of the texture stage, but this run trains segmentation"):
        train_stage(PRESETS["segmentation-tiny"], None, tmp_path, dataset=seg_data, progress=False)
    wider = cfg.__class__(**{**cfg.__dict__, "width": 8})
    with pytest.raises(InputError, match="networks differ"):
        train_stage(wider, None, tmp_path, dataset=data, progress=False)
    ck.write_bytes(ck.read_bytes()[:100])
    with pytest.raises(InputError, match="corrupt or unreadable checkpoint"):
        train_stage(cfg, None, tmp_path, dataset=data, progress=False)


@pytest.mark.usefixtures("one_torch_thread")  # 300 steps of a width-8 net at batch 1: small ops
def test_overfit_one_sample(completion_data, tmp_path):
    """One sample, reconstruction terms only: the L1 loss falls at least tenfold."""
    data = load_stage_data(completion_data, "texture", progress=False)
    one = {k: v[:1] for k, v in data.items()}
    cfg = TrainConfig(stage="texture", width=8, n_down=2, n_res=2, batch_size=1, steps=300, lr=2e-3,
                      weights=LossWeights(gan=0.0, l1=1.0, dssim=0.0), log_every=1000, image_every=1000, ckpt_every=1000)
    first = train_stage(cfg.__class__(**{**cfg.__dict__, "steps": 1}), None, tmp_path / "first", dataset=one, progress=False)
    last = train_stage(cfg, None, tmp_path / "last", dataset=one, progress=False)
    assert last["losses"]["l1"] < first["losses"]["l1"] / 10, (first["losses"], last["losses"])


def test_cli_train_errors(completion_data, tmp_path, capsys):
    from diffav.cli.main import main

    assert main(["train", "texture", "--data", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert "no dataset manifest" in capsys.readouterr().err
    assert main(["train", "texture", "--data", str(completion_data), "--out", str(tmp_path), "--config", "segmentation-tiny"]) == 2
    assert "trains the segmentation stage, not texture" in capsys.readouterr().err
    assert main(["train", "texture", "--data", str(completion_data), "--out", str(tmp_path), "--set", "bogus=1"]) == 2
    assert "unknown training setting" in capsys.readouterr().err


def test_torchrun_two_cpu_processes(completion_data, tmp_path):
    """Data parallel on gloo: both processes step together and rank 0 writes one model."""
    torchrun = Path(sys.executable).parent / "torchrun"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node", "2", str(REPO / "train" / "train.py"), "segmentation",
                        "--data", str(completion_data), "--out", str(tmp_path), "--config", "segmentation-tiny", "--no-progress",
                        "--set", "steps=3"], check=False, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads((tmp_path / "segmentation.train.json").read_text())
    assert s["processes"] == 2 and s["steps"] == 3
    StageModel.load(tmp_path / "segmentation.safetensors", "segmentation")


def test_cli_complete(completion_data, tiny_models, tmp_path):
    from diffav.cli.main import main
    from diffav.io.images import read_exr, read_label_map

    sample = json.loads((completion_data / "manifest.jsonl").read_text().splitlines()[0])
    inputs = completion_data / Path(sample["files"]["partial_texture"]).parent
    assert main(["complete", "--inputs", str(inputs), "--out", str(tmp_path / "c"), "--model", str(tiny_models)]) == 0
    seg = read_label_map(tmp_path / "c" / "segmentation.png")
    assert seg.shape == (64, 64) and seg.max() < 7
    assert read_exr(tmp_path / "c" / "displacement.exr")["disp.N"].shape == (64, 64)
    assert json.loads((tmp_path / "c" / "complete.json").read_text())["uv_res"] == 64
    assert main(["complete", "--inputs", str(tmp_path / "missing"), "--out", str(tmp_path / "d"), "--model", str(tiny_models)]) == 2


def test_texture_gutter_is_filled_from_the_layout(tiny_models, ctx64):
    c = Completer.load(tiny_models)
    out = c.complete(torch.rand(3, 64, 64), torch.ones(64, 64), torch.ones(64, 64, dtype=torch.long))
    lay = torch.from_numpy(ctx64.layout)
    flat = out.texture.reshape(3, -1)
    src = torch.as_tensor(ctx64.nearest_index())
    assert torch.equal(flat[:, ~lay.reshape(-1)], flat[:, src[~lay.reshape(-1)]])
    assert bool(lay.reshape(-1)[src].all())
