# The onboard models: what `python -m models.export` writes next to this file, with their signatures,
# dtypes and preprocessing constants. sha256 is null here: the export (from your checkpoints) fills it,
# and the runtime refuses a file whose hash or signature differs (`edge models check`).
#   yolo_world   YOLO-World v2-s, open vocabulary: `txt_feats` holds the L2-normalised CLIP text embeddings
#                of the bare class names, exactly the vocabulary (N from 1 to perception.max_text_slots;
#                text_slots: exact). A fixed-N file needs text_slots: padded (zero slots, a warning at start).
#                text_clip: the CLIP the detector was trained with (YOLO-World v2: OpenAI ViT-B/32); the
#                clip_text tower's source must be the same, or the runtime refuses to start.
#                A plain fixed-vocabulary Ultralytics export works too: kind fixed_vocab, `images` only,
#                output [1, 4+nc, anchors], class names from its metadata.
#   sam_encoder  MobileSAM TinyViT image encoder (longest side 1024, SAM mean/std, zero pad).
#   sam_decoder  SAM prompt decoder, the official SAM/MobileSAM ONNX signature (box corners, labels 2 and 3).
#   clip_image   CLIP ViT-B/32 image tower, projected (224 px, bicubic, centre crop, CLIP mean/std).
#   clip_text    CLIP ViT-B/32 text tower, projected (CLIP BPE, 77 tokens, end-of-text pooling).
# precision: TensorRT FP16 or FP32 per model (MobileSAM's encoder is erroneous under FP16: SAM stays fp32).
# dims: each named dimension's [min, opt, max], the TensorRT optimisation profile (one engine per model).
version: 1
weights: null   # the export writes where the weights came from (checkpoint names, or RANDOM INIT)
models:
  yolo_world:
    file: yolo_world.onnx
    sha256: null
    kind: open_vocab
    text_slots: exact
    text_clip: openai
    precision: fp16
    dims: {height: [320, 640, 640], width: [320, 640, 640], num_classes: [1, 8, 32]}
    inputs:
    - name: images
      shape: [1, 3, height, width]
      dtype: float32
    - name: txt_feats
      shape: [1, num_classes, 512]
      dtype: float32
    outputs:
    - name: output0
      shape: [1, num_outputs, anchors]
      dtype: float32
    preprocess:
      pad_value: 114
      scale: 0.00392156862745098
      input_sizes: [640, 320]
  sam_encoder:
    file: sam_encoder.onnx
    sha256: null
    precision: fp32
    inputs:
    - name: image
      shape: [1, 3, 1024, 1024]
      dtype: float32
    outputs:
    - name: image_embeddings
      shape: [1, 256, 64, 64]
      dtype: float32
    preprocess:
      side: 1024
      mean: [123.675, 116.28, 103.53]
      std: [58.395, 57.12, 57.375]
  sam_decoder:
    file: sam_decoder.onnx
    sha256: null
    precision: fp32
    dims: {num_points: [2, 2, 4]}
    inputs:
    - name: image_embeddings
      shape: [1, 256, 64, 64]
      dtype: float32
    - name: point_coords
      shape: [1, num_points, 2]
      dtype: float32
    - name: point_labels
      shape: [1, num_points]
      dtype: float32
    - name: mask_input
      shape: [1, 1, 256, 256]
      dtype: float32
    - name: has_mask_input
      shape: [1]
      dtype: float32
    - name: orig_im_size
      shape: [2]
      dtype: float32
    outputs:
    - name: masks
      shape: [1, 1, height, width]
      dtype: float32
    - name: iou_predictions
      shape: [1, 1]
      dtype: float32
    - name: low_res_masks
      shape: [1, 1, 256, 256]
      dtype: float32
    preprocess:
      mask_threshold: 0.0
      box_labels: [2, 3]
  clip_image:
    file: clip_image.onnx
    sha256: null
    source: openai
    precision: fp16
    dims: {batch: [1, 4, 16]}
    inputs:
    - name: image
      shape: [batch, 3, 224, 224]
      dtype: float32
    outputs:
    - name: image_embeds
      shape: [batch, 512]
      dtype: float32
    preprocess:
      side: 224
      mean: [0.48145466, 0.4578275, 0.40821073]
      std: [0.26862954, 0.26130258, 0.27577711]
      resize: bicubic, shortest side, centre crop
  clip_text:
    file: clip_text.onnx
    sha256: null
    source: openai
    precision: fp16
    dims: {batch: [1, 4, 16]}
    inputs:
    - name: tokens
      shape: [batch, 77]
      dtype: int64
    outputs:
    - name: text_embeds
      shape: [batch, 512]
      dtype: float32
    preprocess: {context_length: 77, tokenizer: CLIP BPE (bpe_simple_vocab_16e6)}
