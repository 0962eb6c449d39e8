"""Tables I and II regenerated together from the models' records and the episodes (``paper_tables``).
"""
