# irdp-train --preset paper: the paper's model size (7 layers, 4 heads, 768 wide, full-width ResNet-18)
# on the sim's 96x96 frames cropped to 84x84 (set window.image_hw / crop_hw for real camera data), and its
# optimisation. Only what differs from the dataclass defaults (the `default` preset) is written here;
# `irdp-train --preset paper --print-config` writes the whole resolved configuration.
window:
  image_hw: [96, 96]
  crop_hw: [84, 84]
model:
  d_model: 768
  n_layers: 7
  vision_width: 64
train:
  batch_size: 64
  max_steps: 60000
  lr: 1.0e-4
  warmup_steps: 1000
