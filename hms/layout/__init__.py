"""Storage layouts: houses sampled from the priors (``sampling``), the stage and its checks.
"""
