//! `expert`: scripted tumour-removal demonstrations of a scene, rendered as RGB-D and written as ROS 2
//! bags in MCAP (issue 7). Being built.
