# Demo run H (not run yet): run G's data (configs/demo_g.yaml: 30000 samples) for 42000 steps,
# about 110 min of training clock at the 153 ms/step run G had on a 2-core Intel Xeon with AMX
# (fused AdamW from step 0; run E spent 10400 steps on the slower AdamW loop). On a 2-core AVX2
# machine a step takes 400-550 ms, too slow for the 2-hour budget: check "min to go" in the log
# after a few hundred steps. Data: configs/demo_g.yaml's three training sets and easy_val.
# Root-orientation weight 1.0 instead of run E's 0.2 (pilots, README section "The demo model").
# Training (add --resume to continue after an interruption; resume is exact):
#   nohup nice uhmr train --config configs/demo_h.yaml --out runs/demo_h --threads 2 --no-progress &
model:
  image_size: 64  # 64 px crops: ~4x cheaper than 128 on the CPU, still shows the part colours
  backbone: {kind: resnet, resnet: {depth: 18, width: 32}}  # half-width ResNet-18
  decoder: {dim: 256, depth: 3, heads: 4, dim_head: 64, mlp_dim: 512}
  position: {hidden_mult: 2}
  camera: {hidden_dim: 256, dropout: 0.1}
loss:  # U-HMR's mean reductions; the keypoint weights are the paper's; no adversarial prior
  keypoints_3d: 0.05
  keypoints_2d: 0.01
  global_orient: 1.0  # paper 0.001; run E 0.2; 1.0 won a 5500-step pilot (README, demo model)
  body_pose: 0.05  # paper 0.001 (pilots: -8% MPJPE, -16% PA-MPJPE after 150 steps)
  betas: 0.005  # paper 0.0005
  adversarial: 0.0
train:
  train_data: data/synth/easy_train,data/synth/easy_train2,data/synth/easy_train3
  val_data: data/synth/easy_val
  lr: 1.0e-3  # from scratch: 100x the paper's fine-tuning lr (1e-5)
  weight_decay: 1.0e-4
  warmup_steps: 300
  schedule: cosine
  batch_size: 8  # small batches: more updates per image on a CPU
  min_views: 1
  max_views: 8
  max_steps: 42000
  log_every: 20
  checkpoint_every: 200
  val_every: 1000
  val_views: [1, 4]
  val_samples: 150
  seed: 0
