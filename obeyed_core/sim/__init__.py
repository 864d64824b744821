"""The SAPIEN UR10e tabletop world: robot model, grocery objects, scenarios, cameras, scripted expert."""
