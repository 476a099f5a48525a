"""Test-only support code: readers of other projects' LCP test files and a plain reference forward
kinematics loop.  Not part of the product: ``tools/build_extension.py`` vendors only ``solver/``,
and the build test checks that none of these modules reaches the extension zip."""

#: Module file names of this package; the extension zip must contain none of them.
MODULES = ("lcp_files.py", "lcp_sequences.py", "reference_kinematics.py")
