# The shipped demo model (model/assets/uhmr_demo.safetensors, run E): U-HMR trained from scratch
# on the project's synthetic renders, on a 2-core Intel Xeon with AMX (99 min of training clock;
# a 2-core AVX2-only AMD EPYC took 2.6-3.6x longer per step: check the log's pace). README, section
# "Training and evaluation", has the results. Data (lighter clutter: configs/synth_demo.json):
#   uhmr synth --config configs/synth_demo.json --out data/synth/easy_train --num-samples 6000 --views 8 8 --seed 21
#   uhmr synth --config configs/synth_demo.json --out data/synth/easy_val --num-samples 200 --views 8 8 --seed 22
#   uhmr synth --config configs/synth_demo.json --out data/synth/easy_train2 --num-samples 12000 --views 8 8 --seed 25
# Training (add --resume to continue after an interruption; resume is exact):
#   nohup nice uhmr train --config configs/demo.yaml --out runs/demo_e --threads 2 --no-progress &
#   (two intra-op threads on an otherwise idle machine; on a loaded one use --threads 1)
model:
  image_size: 64  # 64 px crops: ~4x cheaper than 128 on the CPU, still shows the part colours
  backbone: {kind: resnet, resnet: {depth: 18, width: 32}}  # half-width ResNet-18
  decoder: {dim: 256, depth: 3, heads: 4, dim_head: 64, mlp_dim: 512}
  position: {hidden_mult: 2}
  camera: {hidden_dim: 256, dropout: 0.1}
loss:  # U-HMR's mean reductions; the keypoint weights are the paper's; no adversarial prior
  keypoints_3d: 0.05
  keypoints_2d: 0.01
  global_orient: 0.2  # paper 0.001: 200x; each view's root orientation is not fused, weight it
  body_pose: 0.05  # paper 0.001 (pilots: -8% MPJPE, -16% PA-MPJPE after 150 steps)
  betas: 0.005  # paper 0.0005
  adversarial: 0.0
train:
  train_data: data/synth/easy_train,data/synth/easy_train2
  val_data: data/synth/easy_val
  lr: 1.0e-3  # from scratch: 100x the paper's fine-tuning lr (1e-5)
  weight_decay: 1.0e-4
  warmup_steps: 300
  schedule: cosine
  batch_size: 8  # small batches: more updates per image on a CPU
  min_views: 1
  max_views: 8
  max_steps: 30000
  log_every: 20
  checkpoint_every: 200
  val_every: 1000
  val_views: [1, 4]
  val_samples: 150
  seed: 0
