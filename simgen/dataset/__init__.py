"""Dataset on disk: layout, deterministic atomic writes, manifest, and the two readers."""
