"""Reading and writing the pipeline's artefacts (zarr v3, JSON, CSV)."""
