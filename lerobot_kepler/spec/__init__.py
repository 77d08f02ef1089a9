"""The data contract, the ground floor: feature names and shapes (`features`), robot schemas (`robots`,
`schemas/robots.json`), the paper's chunk packet (`packet`), its encodings (`encodings`), the image input
contract (`images`), which modalities each latent hides (`latents`), the held-out split's hash
(`split_hash`) and which recorded run settings leave the weights unchanged (`run_config`). Pure Python and
numpy/torch: nothing here imports the model, so converters and data readers stay light."""
