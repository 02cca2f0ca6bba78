"""The real-time side: the loop (``loop.py``) and the worker process that runs it (``worker.py``)."""
