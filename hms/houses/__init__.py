"""The shape every house stage shares: its shards (``plan``), its workers, fidelity counts, the checks' process pool.
"""
