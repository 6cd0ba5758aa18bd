"""PhysGaia-Env: live PhysGaia scenes as Gymnasium environments.

Importing the package only registers the env ids (``PhysGaia/<Scene>-v0``) with Gymnasium, by
entry-point string: no Taichi or MuJoCo import happens until an env is made::

    import gymnasium as gym
    import physgaia_env
    gym.register_envs(physgaia_env)
    env = gym.make("PhysGaia/JellyParty-v0", quality="draft", width=160, height=180)

Only scenes that are implemented end to end are registered (`physgaia_env.scenes.SCENES`).
Each id registers ``max_episode_steps`` = the default scene's duration in frames (Gymnasium
adds its ``TimeLimit`` wrapper; the env truncates there itself too), so a ``duration_s``
override longer than the default also needs ``max_episode_steps=`` in ``gym.make``.
"""

from gymnasium.envs.registration import register, registry

from .scenes import SCENES, episode_frames

__version__ = "0.1.0"
ENV_IDS = tuple(f"PhysGaia/{name}-v0" for name in SCENES)

for _name in SCENES:
    _id = f"PhysGaia/{_name}-v0"
    if _id not in registry:
        register(
            id=_id,
            entry_point="physgaia_env.env:PhysGaiaEnv",
            kwargs={"scene": _name},
            max_episode_steps=episode_frames(_name),
            nondeterministic=False,  # same seed, same trajectory (CPU backend, fixed thread count)
        )

__all__ = ["ENV_IDS", "SCENES", "__version__"]
