# The paper's frozen encoders (Stella_en_1.5B_v5 text, DINOv2 patch tokens). Both must already be on
# disk (a directory, or a repo id present in the Hugging Face cache): nothing is downloaded.
base: default.yaml
encoders:
  text: stella
  text_path: dunzhang/stella_en_1.5B_v5
  image: dinov2
  image_path: facebook/dinov2-base
  cache_dir: outputs/feature_cache
