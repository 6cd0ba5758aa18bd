"""Gymnasium wrappers for PhysGaia envs (imported as ``physgaia_env.wrappers``)."""
