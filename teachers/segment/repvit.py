"""RepViT-M1, EdgeTAM's image encoder, built without timm.

transformers builds EdgeTAM's backbone through timm, which cannot be used here (timm and
transformers' timm support both need torchvision), and the default ``EdgeTamConfig()`` asks for
it under a misspelt key (``archirecture``), so timm would build a ResNet-50 instead. labelgen
carries a RepViT-M1 feature backbone with timm's parameter names (so EdgeTAM checkpoints load
unchanged) and swaps it into EdgeTAM configs.

This module is the torch-free part (the backbone's names and the config-dict rewrite, used by the
``edgetam`` adapter before anything heavy loads); the network and ``edgetam_config`` live in the
model module :mod:`teachers.segment.repvit_model`, which imports torch and transformers.
"""

from __future__ import annotations

from typing import Any

from teachers.errors import ConfigError

REPVIT_MODEL_TYPE = "labelgen_repvit"
REPVIT_M1 = {"embed_dim": [48, 96, 192, 384], "depth": [2, 2, 14, 2]}


def edgetam_config_dict(config: dict[str, Any]) -> dict[str, Any]:
    """An EdgeTAM ``config.json`` dict with its timm RepViT-M1 backbone replaced by labelgen's RepViT.

    Works on the dict so that timm-wrapper sub-configs are never parsed (transformers' TimmWrapperConfig
    may need timm just to be read). A timm backbone naming ``repvit_m1`` (or ``repvit_m1.<tag>``), features
    0-3, is replaced; so is a missing one (EdgeTAM's intent). transformers' default config stores
    ``architecture="resnet50"`` with the intended name under the misspelt key ``archirecture``: that name
    is honoured. Anything else is a ConfigError.
    """
    vision = dict(config.get("vision_config") or {})
    timm = vision.get("backbone_config") or {}
    if timm.get("model_type") != REPVIT_MODEL_TYPE:
        kind = timm.get("model_type", "timm_wrapper")
        architecture = str(timm.get("architecture", "repvit_m1"))
        if architecture == "resnet50" and timm.get("archirecture"):
            architecture = str(timm["archirecture"])
        args = timm.get("model_args") or {"features_only": True, "out_indices": [0, 1, 2, 3]}
        channels = list(vision.get("backbone_channel_list") or REPVIT_M1["embed_dim"][::-1])
        if (
            kind != "timm_wrapper"
            or architecture.split(".")[0] != "repvit_m1"
            or not args.get("features_only")
            or list(args.get("out_indices", [])) != [0, 1, 2, 3]
            or channels != REPVIT_M1["embed_dim"][::-1]
        ):
            raise ConfigError(
                f"teacher 'edgetam': vision backbone {kind}:{architecture} ({args}, channels {channels}) is not "
                "supported; only RepViT-M1 features (timm out_indices 0-3) are built, without timm"
            )
        vision["backbone_config"] = {"model_type": REPVIT_MODEL_TYPE, **REPVIT_M1, "in_chans": args.get("in_chans", 3)}
    return {**config, "vision_config": vision}

