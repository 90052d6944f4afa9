"""The ``mponav`` command line.

The estimators do many tiny matrix operations (6×6 covariances, the MPO's ~50×50 matrix
exponentials); a threaded BLAS only adds synchronisation to them, and on a loaded
2-core machine one observer-gain call went from ~1 ms to ~13 ms.  So the command line
asks for one BLAS thread unless the user has set it; this must happen before numpy loads.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
