"""Small helpers with no knowledge of the domain: atomic writes, progress, the TOML reader."""
