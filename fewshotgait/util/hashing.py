"""The package's one content hash: 16 hex digits of SHA-256 over canonical JSON (sorted keys)."""
import hashlib
import json


def stable_hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]
