# KUKA LBR iiwa 14 R820: the project's default robot (model file and sources in iiwa14/).
# Field meanings: gpfl_drake.robot.RobotDescription.
model: package://gpfl_drake/iiwa14/iiwa14.urdf
base_frame: base
q0: [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]   # rad, joints 1-7
limit_margin: 0.1
collection_kp: 1500.0   # the paper's data-collection PD gains
collection_kd: 80.0
# effort_limits / velocity_limits: the model file's (320/320/176/176/110/40/40 N·m)
end_effector_frame: iiwa_link_7
rated_payload: 14.0     # kg, KUKA data sheet
