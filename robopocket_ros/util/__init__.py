"""Utilities: JSON-object text, atomic writes, the package's files, config field metadata,
the node-process supervisor."""
