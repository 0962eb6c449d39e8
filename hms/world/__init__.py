"""The world the stages share: storage priors, container variants, the scene graph types.
"""
