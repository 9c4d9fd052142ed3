"""HDF5 helpers of the learning files: the shared ones of :mod:`flexjoint.h5`."""

from ..h5 import (SCHEMA_VERSION, FileFormatError, atomic_h5, from_str_array,  # noqa: F401
                  git_revision, open_checked, package_versions, provenance, read_dict_attrs,
                  read_provenance, str_array, write_dict_attrs)
