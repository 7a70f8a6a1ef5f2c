"""FunCanon: functional object canonicalization for pose-aware robot action primitives."""

__version__ = "0.1.0"
