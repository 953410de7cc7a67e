"""The checks a sweep makes of each case before any run: those a run makes when it starts."""

from __future__ import annotations

from ..errors import ConfigError
from ..rig.camera import PinholeCamera
from ..rig.reach import TargetAdmission
from ..rig.world import build_model
from ..sim.scenario import scenario_from_dict
from ..sim.targets import check_targets


class StartChecks:
    """The checks a run makes when it starts, before its first tick, as `sim.loop.Loop`
    makes them, in two kinds:

    - `scenario(doc)`: the scenario file's (`scenario_from_dict`): a bad key or value
      raises ConfigError (a type error too, e.g. a table where a number belongs);
    - `refusal(scenario)`: the rig's, for a valid scenario it cannot start: the world's
      (`world.build_model`: joint limits, camera sight, reach, the tool or the robot
      starting inside the surface) and target admission (`sim.targets.check_targets`: the
      target's camera ray meets the surface where the tool can reach). Returns the
      refusal's message, or None. Memoized per scene and target, so that a grid over gains
      builds the world once.
    """

    def __init__(self) -> None:
        self._scenes: dict = {}
        self._targets: dict = {}

    @staticmethod
    def scenario(doc: dict):
        try:
            return scenario_from_dict(doc)
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise ConfigError(str(exc)) from None

    @staticmethod
    def _outcome(check) -> str | None:
        try:
            check()
        except ConfigError as exc:
            return str(exc)
        return None

    def refusal(self, scenario) -> str | None:
        scene = scenario.scene
        if scene not in self._scenes:
            self._scenes[scene] = self._outcome(lambda: build_model(scene, visuals=False))
        if self._scenes[scene] is not None:
            return self._scenes[scene]
        key = (scene, scenario.target)
        if key not in self._targets:
            camera = PinholeCamera.from_config(scene.camera)
            self._targets[key] = self._outcome(
                lambda: check_targets(scenario, TargetAdmission(scene, camera)))
        return self._targets[key]

    def fails_alike(self, doc: dict, message: str) -> bool:
        """Whether `doc` fails the scenario's checks with exactly `message`."""
        try:
            self.scenario(doc)
        except ConfigError as exc:
            return str(exc) == message
        return False
