# irdp-train --preset reduced: the reduced reproduction's network and observations (pipelines/reproduce.py,
# results/README.md), sized so that every table trains on a shared 2-core CPU in about 80 min. Each
# setting was measured against the one it replaced (results/README.md):
# - the whole 48x48 image, no random crop: a crop shifts the wrist view by +-14 mm and hides where the
#   switch or the hole is;
# - one observation step (h_o = 1): with the pose history the policies copy their own motion;
# - sample-prediction: with v-prediction the fast loop's re-denoised rows jump 6-30 mm in one control
#   period in contact (box_flip validation 20/40 -> 38/40).
# The tables' variants layer on this preset (eps, v-prediction, no SSL, ...). Only what differs from the
# dataclass defaults is written here.
window:
  image_hw: [48, 48]
  crop_hw: [48, 48]
  n_obs_steps: 1
model:
  d_model: 128
  n_layers: 2
  vision_width: 16
diffusion:
  prediction: sample
train:
  warmup_steps: 50
  val_every: 400
  ckpt_every: 0
  workers: 0
  threads: 1
