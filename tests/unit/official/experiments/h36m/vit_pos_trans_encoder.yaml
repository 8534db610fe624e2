# Written like the official experiments/h36m/vit_pos_trans_encoder.yaml (same keys and values,
# including its IN_CHANNELS 2048, which the transformer head never reads; the cluster paths are
# placeholders).
IS_TRAIN: True
GPUS: '0'
DATASET:
  SOURCE: h36m
  TRAIN_DATASET: multiview_h36m
  TEST_DATASET: multiview_h36m
  N_VIEWS: 4
  MOCAP: '/data/mocap_data/extra/cmu_mocap.npz'
SMPL:
  MODEL_PATH: /data/mocap_data/extra/smpl
  GENDER: neutral
  NUM_BODY_JOINTS: 23
  JOINT_REGRESSOR_EXTRA: /data/mocap_data/extra/SMPL_to_J19.pkl
  MEAN_PARAMS: /data/mocap_data/extra/smpl_mean_params.npz
EXTRA:
  FOCAL_LENGTH: 5000
MODEL:
  PRETRAINED: /data/pretrained_models/epoch=35-step=1000000.ckpt
  BACKBONE:
    TYPE: vit
    PRETRAINED_WEIGHTS: /data/pretrained_models/vitpose_backbone.pth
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
      context_dim: 1280
    POSITIONAL_ENCODING: 'SinePositionalEncoding3D'
TRAIN:
  LR: 1.0e-05
  WEIGHT_DECAY: 1.0e-4
  BATCH_SIZE: 24
  TOTAL_EPOCHS: 200
LOSS_WEIGHTS:
  KEYPOINTS_3D: 0.05
  KEYPOINTS_2D: 0.01
  GLOBAL_ORIENT: 0.001
  BODY_POSE: 0.001
  BETAS: 0.0005
  ADVERSARIAL: 0.
TEST:
  BATCH_SIZE: 72
  MODEL_FILE: 'output/h36m/vit_pos_trans_encoder/model_best.pth.tar'
