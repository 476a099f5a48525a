"""The solver package, wherever it is: vendored inside the built extension, or beside the add-on in a
source checkout."""

try:
    from . import solver  # noqa: F401  (the built extension vendors solver/ as a sub-package)
except ImportError:
    import solver  # noqa: F401  (source checkout: solver/ next to icap_addon/)
