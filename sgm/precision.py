"""What this machine's CPU does with bf16: the one fact behind every ``auto`` precision setting
(``model.scene_encoder.trunk_bf16``, ``quick_eval.amp``, ``erd.amp``, the ERD bundle's training)."""

from __future__ import annotations

import torch


def bf16_is_fast() -> bool:
    """Whether this CPU runs bf16 matmuls natively (oneDNN's own check: AVX512 or better); an
    AVX2-only CPU falls back to a scalar bf16 dot product, 11x slower than float32 for the ERD
    features and 20x for the ResNet trunk (2-core AMD EPYC), and its oneDNN LSTM refuses bf16."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except Exception:  # pragma: no cover - a build without oneDNN
        return False
