//! Shared by the ROS 1 and MCAP targets: the bag reader over a file, decoding each message it
//! visits as its channel says.

use surgforge_demos::bag::read_bag;
use surgforge_demos::messages::decode;

pub fn read(name: &str, data: &[u8]) {
    let dir = crate::scratch::file(name, data);
    let path = dir.join(name);
    let _ = read_bag(&path, &mut |channel, _, bytes| {
        if let Ok(format) = channel.check_ros(&path) {
            let _ = decode(&channel.msg_type, format, bytes);
        }
        Ok(())
    });
    let _ = surgforge_demos::inspect_bag(&path);
}
