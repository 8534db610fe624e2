# Written like the official experiments/h36m/resnet50.yaml of the first upload: no
# POSITIONAL_ENCODING key (a head without the multi-view position embedding), mlp_dim 2048.
SMPL:
  NUM_BODY_JOINTS: 23
  MEAN_PARAMS: /data/mocap_data/extra/smpl_mean_params.npz
EXTRA:
  FOCAL_LENGTH: 5000
MODEL:
  BACKBONE:
    TYPE: resnet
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
      mlp_dim: 2048
      dim_head: 64
      dropout: 0.0
      emb_dropout: 0.0
      norm: layer
      context_dim: 2048
LOSS_WEIGHTS:
  ADVERSARIAL: 0.0005
