"""cellbot.sim: the simulated rig (physics, camera, firmware back ends) behind the interfaces of a real one."""
