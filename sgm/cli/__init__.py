"""Console scripts (``sgm-*``), each a thin Hydra wrapper around a library function."""
