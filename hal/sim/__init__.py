"""The simulated actuator bank: MuJoCo model of the robot, conventions, actuator and IMU models."""
