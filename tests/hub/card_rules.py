"""What the hub's /api/validate-yaml checks in a model card's metadata, checked here with what the installed
libraries ship: `ModelCard.validate()` posts to huggingface.co itself (not HF_ENDPOINT), which no test may
reach, and the locally served hub (olah) has no such endpoint. The writable test hub answers its own
/api/validate-yaml (the one `push_to_hub` posts to, at HF_ENDPOINT) with these same rules.

- the front matter is YAML that `ModelCard` parses and `ModelCardData(**metadata)` round-trips unchanged;
- `license` is a hub license id: an SPDX identifier (packaging's SPDX list) spelled in lower case;
- `pipeline_tag` is a hub task: one huggingface_hub ships inference types for
  (huggingface_hub.inference._generated.types); huggingface_hub ships no list of all hub tasks;
- `tags` and `datasets` are lists of non-empty strings, `library_name` a non-empty string.
"""

from __future__ import annotations

import importlib.util

from huggingface_hub import ModelCard, ModelCardData
from packaging.licenses import InvalidLicenseExpression, canonicalize_license_expression


def _is_hub_task(tag: str) -> bool:
    return importlib.util.find_spec(f"huggingface_hub.inference._generated.types.{tag.replace('-', '_')}") is not None


def card_errors(content: str) -> list[str]:
    """The reasons the hub would refuse the model card `content` (README.md text); [] when it passes."""
    try:
        data = ModelCard(content, ignore_metadata_errors=False).data.to_dict()
    except Exception as err:  # huggingface_hub raises ValueError or yaml errors for a bad front matter
        return [f"metadata does not parse: {err}"]
    errors = []
    if ModelCardData(**data).to_dict() != data:
        errors.append("metadata does not round-trip through ModelCardData")
    license_id = data.get("license")
    if license_id is not None:
        try:
            valid = license_id == license_id.lower() and canonicalize_license_expression(license_id).lower() == license_id
        except (InvalidLicenseExpression, AttributeError):
            valid = False
        if not valid:
            errors.append(f"license {license_id!r} is not a hub license id (lower-case SPDX)")
    task = data.get("pipeline_tag")
    if task is not None and not (isinstance(task, str) and _is_hub_task(task)):
        errors.append(f"pipeline_tag {task!r} is not a hub task")
    for key in ("tags", "datasets"):
        value = data.get(key)
        if value is not None and not (isinstance(value, list) and all(isinstance(v, str) and v for v in value)):
            errors.append(f"{key} must be a list of names, got {value!r}")
    library = data.get("library_name")
    if library is not None and not (isinstance(library, str) and library):
        errors.append(f"library_name must be a name, got {library!r}")
    return errors
