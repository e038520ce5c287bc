"""IMU sources and joint-angle estimation from MetaMotionRL quaternions."""
