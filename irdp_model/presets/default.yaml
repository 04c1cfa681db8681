# irdp-train --preset default: the dataclass defaults themselves, sized for a 2-core CPU (docs/training.md):
# the sim's 96x96 frames resized to 72x72 and cropped to 64x64, a half-width ResNet-18 and a 4-layer
# 192-wide transformer. Every field and its default is in its dataclass (irdp_model/windows.py,
# model.py, diffusion.py, config.py, rdp.py), so nothing is repeated here;
# `irdp-train --preset default --print-config` writes the whole resolved configuration.
{}
