# Franka Emika Panda arm, no hand (model file and sources in panda/).
# Field meanings: gpfl_drake.robot.RobotDescription.
model: package://gpfl_drake/panda/panda_arm.urdf
base_frame: panda_link0
q0: [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8]  # rad, joints 1-7
limit_margin: 0.1
# collection_kp / collection_kd not given: the iiwa14's 1500 / 80 scaled by the mean joint
# inertia at q0 (1.015 / 3.5605 kg·m²), i.e. about 428 N·m/rad and 22.8 N·m·s/rad.
# effort_limits / velocity_limits: the model file's (87 N·m on joints 1-4, 12 N·m on 5-7)
end_effector_frame: panda_link8   # the flange, 0.107 m past joint 7
rated_payload: 3.0      # kg, Franka data sheet
