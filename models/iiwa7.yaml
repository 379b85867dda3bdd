# KUKA LBR iiwa 7 R800 (model file and sources in iiwa7/).
# Field meanings: gpfl_drake.robot.RobotDescription.
model: package://gpfl_drake/iiwa7/iiwa7.sdf
base_frame: iiwa_link_0   # the SDF has no "base" frame
q0: [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]   # rad, joints 1-7 (the iiwa14's)
limit_margin: 0.1
collection_kp: 1500.0   # the paper's data-collection PD gains
collection_kd: 80.0
# effort_limits / velocity_limits: the model file's (176/176/110/110/110/40/40 N·m)
end_effector_frame: iiwa_link_7
rated_payload: 7.0      # kg, KUKA data sheet
