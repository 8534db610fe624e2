# Demo run A (shipped first, then replaced by configs/demo.yaml): the default synthetic look,
# batch 16, lr 2e-3, 4000 steps; 65 min here. Data:
#   uhmr synth --out data/synth/train_a --num-samples 2000 --views 8 8 --seed 1 --crop-size 128
#   uhmr synth --out data/synth/train_b --num-samples 6000 --views 8 8 --seed 11 --crop-size 128
#   uhmr synth --out data/synth/val     --num-samples 200  --views 8 8 --seed 2  --crop-size 128
# Training:
#   nohup nice uhmr train --config configs/demo_a.yaml --out runs/demo --threads 1 --no-progress &
model:
  image_size: 64  # 64 px crops: ~4x cheaper than 128 on the CPU, still shows the part colours
  backbone: {kind: resnet, resnet: {depth: 18, width: 32}}  # half-width ResNet-18
  decoder: {dim: 256, depth: 3, heads: 4, dim_head: 64, mlp_dim: 512}
  position: {hidden_mult: 2}
  camera: {hidden_dim: 256, dropout: 0.1}
loss:  # U-HMR's mean reductions; the keypoint weights are the paper's; no adversarial prior
  keypoints_3d: 0.05
  keypoints_2d: 0.01
  global_orient: 0.05  # paper 0.001: 50x, from scratch the rotation targets speed learning up
  body_pose: 0.05  # paper 0.001 (pilots: -8% MPJPE, -16% PA-MPJPE after 150 steps)
  betas: 0.005  # paper 0.0005
  adversarial: 0.0
train:
  train_data: data/synth/train_a,data/synth/train_b
  val_data: data/synth/val
  lr: 2.0e-3  # from scratch: 200x the paper's fine-tuning lr (1e-5); pilots: 2e-3 > 1e-3
  weight_decay: 1.0e-4
  warmup_steps: 200
  schedule: cosine
  batch_size: 16
  min_views: 1
  max_views: 8
  max_steps: 4000
  log_every: 20
  checkpoint_every: 100
  val_every: 250
  val_views: [1, 4]
  val_samples: 150
  seed: 0
