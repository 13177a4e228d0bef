"""The readers: formats, decoders, framing, mounts, hostile files."""
