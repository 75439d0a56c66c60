"""OmniFit data: the body model and everything made from it (synthesis, shards, pipeline)."""

__version__ = "0.1.0"
