"""Bundles for hardware: Parquet failure sets and policies with self-describing schema metadata."""

from hardware_export.parquet import (BundleError, read_failure_set, read_policy, write_failure_set,
                                     write_policy)

__all__ = ["BundleError", "read_failure_set", "read_policy", "write_failure_set", "write_policy"]
