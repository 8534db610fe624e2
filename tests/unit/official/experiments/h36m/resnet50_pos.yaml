# Written like the official experiments/h36m/resnet50_pos.yaml (same keys and values; the
# cluster paths are placeholders). Read with plain YAML by model.networks.official_config.
IS_TRAIN: True
GPUS: '0'
OUTPUT_DIR: output
LOG_DIR: logs
DATASET:
  COLOR_RGB: true
  SOURCE: h36m
  TRAIN_DATASET: multiview_h36m
  TEST_DATASET: multiview_h36m
  ROOT: '/data/mocap_data/'
  TRAIN_SUBSET: train
  TEST_SUBSET: validation
  DATA_FORMAT: 'zip'
  CROP: True
  ROT_FACTOR: 0
  SCALE_FACTOR: 0
  N_VIEWS: 4
  WITH_DAMAGED: False
  PREFETCH: False
  MOCAP: '/data/mocap_data/extra/cmu_mocap.npz'
GENERAL:
  NUM_WORKERS: 8
SMPL:
  MODEL_PATH: /data/mocap_data/extra/smpl
  GENDER: neutral
  NUM_BODY_JOINTS: 23
  JOINT_REGRESSOR_EXTRA: /data/mocap_data/extra/SMPL_to_J19.pkl
  MEAN_PARAMS: /data/mocap_data/extra/smpl_mean_params.npz
EXTRA:
  FOCAL_LENGTH: 5000
MODEL:
  BACKBONE:
    TYPE: resnet
    PRETRAINED_WEIGHTS: /data/pretrained_models/pose_coco/pose_resnet_50_256x192.pth
    NUM_LAYERS: 50
  IMAGE_SIZE:
  - 256
  - 256
  SMPL_HEAD:
    TYPE: transformer_decoder
    IN_CHANNELS: 2048
    TRANSFORMER_DECODER:
      depth: 6
      heads: 8
      mlp_dim: 1024
      dim_head: 64
      dropout: 0.0
      emb_dropout: 0.0
      norm: layer
      context_dim: 2048
    POSITIONAL_ENCODING: 'SinePositionalEncoding3D'
TRAIN:
  RESUME: True
  LR: 1.0e-05
  WEIGHT_DECAY: 1.0e-4
  BATCH_SIZE: 72
  RENDER_MESH: False
  TOTAL_EPOCHS: 200
  LOG_INTERVAL: 100
LOSS_WEIGHTS:
  KEYPOINTS_3D: 0.05
  KEYPOINTS_2D: 0.01
  GLOBAL_ORIENT: 0.001
  BODY_POSE: 0.001
  BETAS: 0.0005
  ADVERSARIAL: 0.
TEST:
  BATCH_SIZE: 72
  MODEL_FILE: 'output/h36m/resnet50_pos/model_best.pth.tar'
