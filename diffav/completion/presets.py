"""Named training presets, one per completion stage (plus tiny ones for smoke tests). In the
package, so ``diffav train`` works from an installed wheel; ``train/configs.py`` re-exports them.

The loss weights are the paper's lambda_1..4 (GAN, L1, VGG-19 perceptual, DSSIM). The shipped
models were trained with the plain stage presets at 128² UV on a 2-core CPU; ``*-gpu`` presets are
wider networks for a GPU run.
"""

from __future__ import annotations

from dataclasses import replace

from diffav.completion.training import LossWeights, TrainConfig
from diffav.errors import InputError

_TINY = {"width": 4, "n_down": 2, "n_res": 1, "critic_width": 8, "critic_layers": 2, "steps": 2, "batch_size": 2,
         "log_every": 1, "image_every": 1, "ckpt_every": 1}

PRESETS: dict[str, TrainConfig] = {
    "texture": TrainConfig(stage="texture", weights=LossWeights(gan=1.0, l1=100.0, perceptual=10.0, dssim=50.0)),
    "segmentation": TrainConfig(stage="segmentation", weights=LossWeights(gan=1.0, l1=100.0)),
    "displacement": TrainConfig(stage="displacement", weights=LossWeights(gan=1.0, l1=100.0, dssim=50.0)),
}
# The texture generator that corrects the structural prior (issue 11): the shipped texture
# network's size, seeded from its weights, an attention block at the bottleneck. No critic: on
# the shared 2-core CPU it would take most of a step, and a residual on top of copied texels has
# less to invent than a texture from scratch. Trained by train/train_texture_prior.py.
PRESETS["texture-prior"] = TrainConfig(stage="texture_prior", weights=LossWeights(gan=0.0, l1=100.0, perceptual=10.0, dssim=50.0),
                                       global_block="attention", init_from="shipped:texture", steps=20_000)
# The learned completion (issue 26, ``--completion learned``): the structural prior + a residual
# with four Fast Fourier Convolution blocks at the bottleneck (diffav.completion.residual_generator),
# on labels, prior sources and coordinates. L1 + DSSIM + ΔE00 (weighted 1: a 10 ΔE00 error costs
# about what an L1 of 0.1 does). No critic on the CPU: on the shared 2-core machine (load 12-15,
# one torch thread, 128², batch 4) a step took 70 s with it at weight 0.1 (its gradient penalty's
# double backward) against 3.0 s without; the -gpu preset trains with it. Width 16 at 128² UV:
# the shipped networks' size, what two shared cores train in hours (see the model card).
PRESETS["texture-residual"] = TrainConfig(stage="texture_residual", width=16, n_down=3, n_res=4, res_blocks="ffc",
                                          weights=LossWeights(gan=0.0, l1=100.0, dssim=50.0, delta_e=1.0), steps=20_000,
                                          batch_size=4, lr=2e-4, ckpt_every=100, image_every=500, threads=1)
for _stage in list(PRESETS):
    PRESETS[f"{_stage}-tiny"] = replace(PRESETS[_stage], **_TINY)
    PRESETS[f"{_stage}-gpu"] = replace(PRESETS[_stage], width=64, n_res=9, critic_width=64, batch_size=16, steps=50_000)


# The length network of `diffav edit length` (train/train_length.py): the shipped generators' size,
# trained on UV-space pairs of generated subjects at other sleeve and trouser lengths. Its output
# has six channels (texture and label colours), which TensorBoard's image grid cannot show.
# No critic: on a shared 2-core CPU the critic and its gradient penalty tripled the step time,
# and the net mostly carries colours a few texels over; a larger step and batch 4 buy more updates.
PRESETS["length"] = TrainConfig(stage="length", weights=LossWeights(gan=0.0, l1=100.0, dssim=50.0), steps=3000,
                                batch_size=4, lr=5e-4, max_minutes=45.0, image_every=10**9)
# (the shipped weights fit neither the tiny nor the wide generator; the shipped segmentation
# network works at 128² only, so the tiny preset's priors take the ground-truth labels)
PRESETS["texture-prior-tiny"] = replace(PRESETS["texture-prior-tiny"], init_from=None, prior_segmentation="gt")
PRESETS["texture-prior-gpu"] = replace(PRESETS["texture-prior-gpu"], init_from=None)
# The GPU run of the learned completion: wider, the paper's critic weight, bigger batches, all threads.
PRESETS["texture-residual-gpu"] = replace(PRESETS["texture-residual-gpu"], n_res=6, batch_size=16, threads=0,
                                          weights=replace(PRESETS["texture-residual"].weights, gan=1.0))
# (the smoke test runs the critic too, so the GPU preset's path is covered)
PRESETS["texture-residual-tiny"] = replace(PRESETS["texture-residual-tiny"], prior_segmentation="gt", threads=0,
                                           weights=replace(PRESETS["texture-residual"].weights, gan=0.1))
PRESETS["length-tiny"] = replace(PRESETS["length"], **{**_TINY, "image_every": 10**9}, max_minutes=0.0)


def preset(name: str) -> TrainConfig:
    """The preset called ``name`` (a stage name gives that stage's default)."""
    if name not in PRESETS:
        raise InputError(f"unknown training preset {name!r}; presets: {', '.join(sorted(PRESETS))}")
    return PRESETS[name]
