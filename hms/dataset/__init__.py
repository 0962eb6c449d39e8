"""The train/test split: targets per test house (``targets``), one scene graph per file, the index.
"""
