"""Networks for the three completion stages (texture, segmentation, displacement in UV space):
the ResNet generator, the conditional patch critic, the WGAN-GP / L1 / DSSIM losses and the
VGG-19 perceptual loss."""

from diffav.nn.critic import CriticConfig, PatchCritic
from diffav.nn.generator import GeneratorConfig, ResnetGenerator
from diffav.nn.losses import (
    MS_SSIM_WEIGHTS,
    DSSIMLoss,
    MaskedL1Loss,
    dssim,
    gradient_penalty,
    l1_loss,
    ms_ssim,
    wgan_critic_loss,
    wgan_generator_loss,
)
from diffav.nn.vgg import PerceptualLoss, VGG19Features, load_vgg19

__all__ = [
    "MS_SSIM_WEIGHTS",
    "CriticConfig",
    "DSSIMLoss",
    "GeneratorConfig",
    "MaskedL1Loss",
    "PatchCritic",
    "PerceptualLoss",
    "ResnetGenerator",
    "VGG19Features",
    "dssim",
    "gradient_penalty",
    "l1_loss",
    "load_vgg19",
    "ms_ssim",
    "wgan_critic_loss",
    "wgan_generator_loss",
]
