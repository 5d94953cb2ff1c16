"""The lowest layer of idve-bench: helpers that import nothing of ours.

``core.seeding`` (one generator per purpose), ``core.io`` (canonical JSON, hashes, checksums, atomic
writes, safe JSON reads), ``core.provenance`` (git commit, package versions), ``core.code_hash`` (normalised
code hashes) and ``core.runtime`` (device and thread choice). Every other layer may import it; it imports none.
"""
