"""The encoders of the paper's §4.2: networks, training loop, encoder files.

Everything outside the tdc/vae stages embeds through `embed` (or `load_encoder`
once, then call the `Encoder`): uint8[N, W, W, 3] → float32[N, d].
"""

from stages.encoders.files import Encoder, EncoderFileError, embed, load_encoder, save_encoder

__all__ = ["Encoder", "EncoderFileError", "embed", "load_encoder", "save_encoder"]
