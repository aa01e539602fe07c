"""Bundles for hardware: Parquet failure sets and policies with self-describing schema metadata,
and the bundles/<task>/<run_id>/ folders built from them (hardware_export.bundle)."""

from hardware_export.bundle import Bundle, load_bundle, write_bundle
from hardware_export.parquet import (ArrayColumn, BundleError, read_failure_set, read_policy,
                                     write_failure_set, write_policy)

__all__ = ["ArrayColumn", "Bundle", "BundleError", "load_bundle", "read_failure_set",
           "read_policy", "write_bundle", "write_failure_set", "write_policy"]
