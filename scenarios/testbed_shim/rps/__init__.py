"""An ``rps``-compatible shim over fleetbench's simulator, for running testbed scripts locally.

Not installed as ``rps``: ``fleetbench testbed run`` puts this folder's parent on the script's
``PYTHONPATH`` for that one process only.
"""
