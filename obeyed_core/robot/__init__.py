"""The robot model: a UR10e arm with a Robotiq-2F-85-like parallel gripper and a wrist camera, no simulator.

Everything here is plain numpy / trimesh, so a segmenter for real robots, the teleop controller, the 3D
view and a policy can use it without SAPIEN: `ur10e` (joints, DH forward kinematics, TCP and wrist camera
frames), `gripper` (finger stroke, pads, TCP offsets), `ik` (closed-form inverse kinematics), `geometry`
(the per-link primitives and the URDF joint chain), `capsules` (the robot's outline for labelling it in
images) and `urdf` (the generated URDF + meshes the simulator loads and the 3D view draws).
"""
