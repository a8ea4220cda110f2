# This message communicates ROS Time.
int32 sec
uint32 nanosec
