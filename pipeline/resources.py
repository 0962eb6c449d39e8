"""Resources: which profile a run uses. Everything else follows from the profile file."""


import os

from dagster import ConfigurableResource
from pydantic import Field

from hms.core.config import Profile
from hms.profiles import load_profile


def default_profile() -> str:
    return os.environ.get("HMS_PROFILE", "quick")


class HMSProfile(ConfigurableResource):
    """The run profile (``assets/profiles/<name>.yaml``, or a path to a profile file)."""

    profile: str = Field(default_factory=default_profile, description="profile name (ci, quick, paper) or YAML path")

    device: str = Field(default="", description="cpu or cuda: overrides the profile's training.device "
                        "(empty: the profile's own)")

    def load(self) -> Profile:
        from hms.core.home import keep_caches_inside

        profile = load_profile(self.profile)
        keep_caches_inside(profile.name)  # matplotlib's, torch's, ... caches in runs/<profile>/.home, not ~
        return profile.on_device(self.device) if self.device else profile
