"""Auxiliary objectives, one file each; they know tensors, not agents or environments."""

from .curl import CurlInfoNCE, curl_loss
from .infonce import bilinear_scores, info_nce
from .mvmi import MultiViewInfoNCE, mvmi_loss
from .pred import prediction_loss
from .tmi import TemporalInfoNCE, tmi_loss

__all__ = [
    "CurlInfoNCE", "MultiViewInfoNCE", "TemporalInfoNCE", "bilinear_scores", "curl_loss",
    "info_nce", "mvmi_loss", "prediction_loss", "tmi_loss",
]
