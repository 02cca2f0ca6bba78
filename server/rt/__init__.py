"""The real-time side: the loop (``loop.py``), the worker process that runs it
(``worker.py``) and the server's handle on that process (``supervisor.py``)."""
