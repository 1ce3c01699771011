"""Fitting on a Dask cluster (``btfcl fit --cluster``, ``btfcl batch``): the tiles of one
material run as tasks on the workers, each worker reading its tiles from a chunked store it
can reach and fitting them on its own OpenCL device; the client assembles the same output a
single process writes. Needs the ``cluster`` extra (``pip install 'btfcl[cluster]'``)."""
