"""Sub-commands of the ``lapctl`` command line (one module each)."""
