"""Test-only support code: readers of other projects' LCP test files, a plain reference forward
kinematics loop, an independent raw C3D reader, generators of pressing captures and glove subjects
with their truth, a fingertip-over-a-plate set-up.  Not part of the product: ``tools/build_extension.py``
vendors only ``solver/``, and the build test checks that none of these modules reaches the extension zip."""

from pathlib import Path

#: Module file names of this package; the extension zip must contain none of them.
MODULES = tuple(sorted(p.name for p in Path(__file__).parent.glob("*.py") if p.name != "__init__.py"))
