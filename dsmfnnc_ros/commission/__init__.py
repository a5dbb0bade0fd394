"""dsmfnnc-commission: identify a running rig and write its own controller configuration (cli.py)."""
