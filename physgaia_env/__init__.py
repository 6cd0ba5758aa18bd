"""PhysGaia-Env: live PhysGaia scenes as Gymnasium environments (see README)."""
