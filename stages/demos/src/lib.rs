//! `demos`: recordings (ROS 2 bags in MCAP, ROS 1 bags, recording folders, JIGSAWS) or the scripted
//! expert → episodes on the camera clock, with tool states interpolated onto it.
//!
//! Not built yet (issues 5 and 7).
