"""The encoder, one floor above the data contract: its config (`configuration_kepler`), the frozen ViT
(`backbone`, `backbone_weights`), the fuser (`fuser`), the predictors (`predictors`), the encoder module
(`modeling_kepler`, a huggingface_hub PyTorchModelHubMixin), checkpoint I/O (`hub`) and its model card
(`card`). Imports `lerobot_kepler.spec` only."""
