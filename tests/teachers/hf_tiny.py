"""Tiny random transformers models for the HF teacher tests, saved with ``save_pretrained``.

Sizes are chosen to run in well under a second per forward on a CPU; nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

SAM_INPUT = 256  # square network input of the tiny SAM 2 / EdgeTAM models
SAM_FEATURE_SIZES = [[SAM_INPUT // 4] * 2, [SAM_INPUT // 8] * 2, [SAM_INPUT // 16] * 2]
TINY_REPVIT = {"embed_dim": [8, 16, 24, 32], "depth": [1, 2, 1, 1]}


def depth_anything_config() -> Any:
    """A 4-layer DINOv2-S-shaped Depth Anything V2 config with 16-dim tokens."""
    from transformers import DepthAnythingConfig

    backbone = {
        "model_type": "dinov2",
        "image_size": 518,
        "patch_size": 14,
        "hidden_size": 16,
        "num_hidden_layers": 4,
        "num_attention_heads": 2,
        "intermediate_size": 32,
        "out_indices": [1, 2, 3, 4],
        "reshape_hidden_states": False,
    }
    return DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=16,
        neck_hidden_sizes=[8, 8, 16, 16],
        fusion_hidden_size=8,
        head_hidden_size=4,
    )


def prompt_and_decoder(hidden: int) -> dict[str, Any]:
    """Prompt-encoder and mask-decoder kwargs of a SAM 2 / EdgeTAM config at ``hidden`` channels."""
    return {
        "prompt_encoder_config": {"hidden_size": hidden, "image_size": SAM_INPUT, "patch_size": 16},
        "mask_decoder_config": {
            "hidden_size": hidden,
            "mlp_dim": 2 * hidden,
            "num_attention_heads": 2,
            "iou_head_hidden_dim": hidden,
        },
        # Larger than the default 0.02 so that random mask logits are O(1), not O(1e-5).
        "initializer_range": 0.3,
    }


def sam2_config() -> Any:
    """A 5-block Hiera SAM 2 config at a 256 x 256 input (low-res masks 64 x 64)."""
    from transformers import Sam2Config, Sam2HieraDetConfig, Sam2VisionConfig

    hiera = Sam2HieraDetConfig(
        hidden_size=8,
        num_attention_heads=1,
        image_size=[SAM_INPUT, SAM_INPUT],
        blocks_per_stage=[1, 1, 2, 1],
        embed_dim_per_stage=[8, 16, 32, 64],
        num_attention_heads_per_stage=[1, 1, 1, 1],
        window_size_per_stage=[8, 4, 4, 4],
        global_attention_blocks=[3],
        window_positional_embedding_background_size=[4, 4],
    )
    vision = Sam2VisionConfig(
        backbone_config=hiera,
        backbone_channel_list=[64, 32, 16, 8],
        backbone_feature_sizes=SAM_FEATURE_SIZES,
        fpn_hidden_size=32,
    )
    return Sam2Config(vision_config=vision, **prompt_and_decoder(32))


def edgetam_config() -> Any:
    """A tiny EdgeTAM config whose vision backbone is teachers.segment.repvit_model's RepViT at tiny widths."""
    from transformers import EdgeTamConfig, EdgeTamVisionConfig

    from teachers.segment.repvit_model import RepVitBackboneConfig

    vision = EdgeTamVisionConfig(
        backbone_config=RepVitBackboneConfig(**TINY_REPVIT),
        backbone_channel_list=TINY_REPVIT["embed_dim"][::-1],
        backbone_feature_sizes=SAM_FEATURE_SIZES,
        fpn_hidden_size=32,
    )
    return EdgeTamConfig(vision_config=vision, **prompt_and_decoder(32))


def save(model_class: Any, config: Any, path: Path, seed: int = 0) -> Path:
    """Build ``model_class(config)`` with seeded random weights and ``save_pretrained`` it to ``path``."""
    import torch

    torch.manual_seed(seed)
    model = model_class(config).eval()
    model.save_pretrained(path)
    return path


def save_segmenters(root: Path) -> dict[str, Path]:
    """Tiny SAM 2 and EdgeTAM model dirs under ``root``, keyed by teacher name."""
    from transformers import EdgeTamModel, Sam2Model

    return {
        "sam2": save(Sam2Model, sam2_config(), root / "sam2"),
        "edgetam": save(EdgeTamModel, edgetam_config(), root / "edgetam"),
    }


# --- tiny depth-estimation checkpoints of other families, for the hf-depth teacher ---

IMAGENET_MEAN = [0.485, 0.456, 0.406]
IMAGENET_STD = [0.229, 0.224, 0.225]


def depth_anything_metric_config() -> Any:
    """:func:`depth_anything_config` with the metric head (sigmoid x max_depth) of the metric checkpoints."""
    config = depth_anything_config()
    config.depth_estimation_type = "metric"
    config.max_depth = 20
    return config


def dpt_config() -> Any:
    """A 4-layer ViT DPT (MiDaS-style relative depth) with 8-pixel patches at a 32 x 32 input.

    transformers' plain-ViT DPT only takes square inputs (its reassemble stage assumes a square
    grid), as the dpt-large checkpoints are run (keep_aspect_ratio false)."""
    from transformers import DPTConfig

    return DPTConfig(
        hidden_size=16,
        num_hidden_layers=4,
        num_attention_heads=2,
        intermediate_size=32,
        image_size=32,
        patch_size=8,
        backbone_out_indices=[0, 1, 2, 3],
        neck_hidden_sizes=[8, 8, 16, 16],
        fusion_hidden_size=8,
    )


def zoedepth_config() -> Any:
    """A tiny ZoeDepth (4-layer BEiT, one 8-bin metric head). ``initializer_range`` 0.2 so that the
    random metric head is not constant (at the default 0.02 it is ln 2 everywhere)."""
    from transformers import ZoeDepthConfig

    backbone = {
        "model_type": "beit",
        "image_size": 64,
        "patch_size": 16,
        "hidden_size": 16,
        "num_hidden_layers": 4,
        "num_attention_heads": 2,
        "intermediate_size": 32,
        "use_relative_position_bias": True,
        "reshape_hidden_states": False,
        "out_features": ["stage1", "stage2", "stage3", "stage4"],
    }
    return ZoeDepthConfig(
        backbone_config=backbone,
        neck_hidden_sizes=[8, 8, 16, 16],
        fusion_hidden_size=8,
        num_relative_features=8,
        bottleneck_features=8,
        bin_embedding_dim=8,
        num_attractors=[4, 2, 2, 1],
        bin_configurations=[{"n_bins": 8, "min_depth": 0.001, "max_depth": 10.0}],
        initializer_range=0.2,
    )


def glpn_config() -> Any:
    """A tiny GLPN (4 one-block Mix Transformer stages)."""
    from transformers import GLPNConfig

    return GLPNConfig(
        num_encoder_blocks=4,
        depths=[1, 1, 1, 1],
        sr_ratios=[8, 4, 2, 1],
        hidden_sizes=[8, 8, 16, 16],
        num_attention_heads=[1, 1, 2, 2],
        decoder_hidden_size=8,
        head_hidden_size=8,
    )


def write_processor_config(path: Path, image_processor_type: str, **settings: Any) -> Path:
    """Write ``path/preprocessor_config.json`` naming ``image_processor_type`` with ``settings``
    (the keys a checkpoint's file holds; missing keys take the processor class's defaults)."""
    import json

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    payload = {"image_processor_type": image_processor_type, **settings}
    (path / "preprocessor_config.json").write_text(json.dumps(payload, indent=2))
    return path


def save_varied(
    model_class: Any, config: Any, path: Path, seed: int = 0, std: float = 0.5, prefix: str = "head."
) -> Path:
    """:func:`save` with the parameters under ``prefix`` re-drawn from N(0, std^2): the tiny random
    Depth Anything heads otherwise give a constant map (0 after the relative head's ReLU, max_depth / 2
    from the metric head's sigmoid), which would hide a wrong resize or crop."""
    import torch

    torch.manual_seed(seed)
    model = model_class(config).eval()
    generator = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for name, param in model.named_parameters():
            if name.startswith(prefix):
                param.copy_(torch.randn(param.shape, generator=generator) * std)
    model.save_pretrained(path)
    return path
