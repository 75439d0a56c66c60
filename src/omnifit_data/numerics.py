"""Process-wide floating-point settings that make results independent of memory layout.

MKL (torch's BLAS on x86) may pick kernels by the alignment of its inputs, so the same matrix
product can differ in the last bits between two processes. On an AMD EPYC (AVX2) that made an
evaluation run's pool workers disagree with a one-process run by 0.02 cm on a fit that the Adam
schedule amplifies. ``MKL_CBWR=AUTO,STRICT`` (conditional numerical reproducibility, strict mode)
keeps MKL's instruction set and fixes the order of its sums; it cost nothing measurable on the
landmark network. MKL reads the variable once, when it first runs, so it is set here, by every
OmniFit package's ``__init__``, before anything imports torch; a variable the user set wins. A
script that imports and runs torch before it imports OmniFit keeps MKL's default (set
``MKL_CBWR`` in the environment there). Worker processes inherit it.
"""

import os

os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")
