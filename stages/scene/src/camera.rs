//! The pinhole camera looking at the tumour, image projection, and the tools' start poses.

use crate::geometry::{M3, V3, add, cross, dot, from_columns, normalize, quaternion_xyzw, scale, sub};

/// A pinhole camera in the scene frame. Its frame is the optical one (ROS `*_optical_frame`):
/// +x right in the image, +y down, +z forward along the view direction.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Optical centre, scene frame.
    pub position: V3,
    /// Columns: the camera's x, y, z axes in the scene frame.
    pub rotation: M3,
    /// The point looked at, scene frame.
    pub look_at: V3,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    pub fov_y_deg: f64,
}

impl Camera {
    /// A camera at `target + distance · normal` looking back along −`normal` at `target`. Image up
    /// is the scene's +z (superior) made perpendicular to the view, or +y (anterior) when the view
    /// runs within ~18° of the S axis. Square pixels: fy = (height / 2) / tan(fov_y / 2), fx = fy;
    /// the principal point is the image centre (width / 2, height / 2), pixel centres at +0.5.
    pub fn looking_at(target: V3, normal: V3, distance: f64, fov_y_deg: f64, width: u32, height: u32) -> Camera {
        let z = scale(normal, -1.0);
        let up = if normal[2].abs() > 0.95 { [0.0, 1.0, 0.0] } else { [0.0, 0.0, 1.0] };
        let up_perp = normalize(sub(up, scale(z, dot(up, z)))).unwrap_or([0.0, 1.0, 0.0]);
        let y = scale(up_perp, -1.0);
        let x = cross(y, z);
        let fy = (height as f64 / 2.0) / (fov_y_deg.to_radians() / 2.0).tan();
        Camera {
            position: add(target, scale(normal, distance)),
            rotation: from_columns(x, y, z),
            look_at: target,
            fx: fy,
            fy,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            width,
            height,
            fov_y_deg,
        }
    }

    /// The axes of the camera frame in the scene frame.
    pub fn axes(&self) -> [V3; 3] {
        let r = &self.rotation;
        [[r[0][0], r[1][0], r[2][0]], [r[0][1], r[1][1], r[2][1]], [r[0][2], r[1][2], r[2][2]]]
    }

    /// A scene point in the camera frame.
    pub fn to_camera(&self, p: V3) -> V3 {
        let d = sub(p, self.position);
        self.axes().map(|a| dot(a, d))
    }

    /// Pixel coordinates (u right, v down) of a scene point in front of the camera.
    pub fn project(&self, p: V3) -> Option<[f64; 2]> {
        let c = self.to_camera(p);
        (c[2] > 0.0).then(|| [self.fx * c[0] / c[2] + self.cx, self.fy * c[1] / c[2] + self.cy])
    }

    /// The intrinsics matrix K, row-major.
    pub fn k(&self) -> [[f64; 3]; 3] {
        [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
    }

    /// The optical frame's orientation, quaternion (x, y, z, w).
    pub fn quaternion(&self) -> [f64; 4] {
        quaternion_xyzw(&self.rotation)
    }
}

/// Twice the signed area of a closed image polygon (u right, v down): positive when it runs
/// clockwise as seen on the screen.
pub fn screen_clockwise_area2(px: &[[f64; 2]]) -> f64 {
    (0..px.len())
        .map(|i| {
            let (a, b) = (px[i], px[(i + 1) % px.len()]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum()
}

/// A tool's start pose in the scene frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolPose {
    pub position: V3,
    /// Columns: the tool's x, y, z axes. +z points from the tool to the tumour centroid (the
    /// approach direction), +y is image-up made perpendicular to it, x = y × z.
    pub rotation: M3,
}

impl ToolPose {
    pub fn quaternion(&self) -> [f64; 4] {
        quaternion_xyzw(&self.rotation)
    }
}

/// The start pose of a tool at `side` (−1 image-left, +1 image-right) of the tumour:
/// `centroid + side · (radius + clearance) · x_cam − height · z_cam`.
pub fn tool_pose(camera: &Camera, centroid: V3, radius: f64, clearance: f64, height: f64, side: f64) -> ToolPose {
    let [xc, yc, zc] = camera.axes();
    let position = add(add(centroid, scale(xc, side * (radius + clearance))), scale(zc, -height));
    let z = normalize(sub(centroid, position)).unwrap_or(zc);
    let image_up = scale(yc, -1.0);
    let y = normalize(sub(image_up, scale(z, dot(image_up, z)))).unwrap_or(xc);
    let x = cross(y, z);
    ToolPose { position, rotation: from_columns(x, y, z) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::quat_rotate;

    #[test]
    fn camera_looks_along_minus_normal_with_superior_up() {
        let cam = Camera::looking_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 100.0, 60.0, 640, 480);
        assert_eq!(cam.position, [100.0, 0.0, 0.0]);
        assert_eq!(cam.project([0.0, 0.0, 0.0]), Some([320.0, 240.0]));
        // Superior is up (smaller v).
        let up = cam.project([0.0, 0.0, 10.0]).unwrap();
        assert!(up[1] < 240.0);
        let q = cam.quaternion();
        let z = quat_rotate(q, [0.0, 0.0, 1.0]);
        assert!((z[0] + 1.0).abs() < 1e-12);
        assert!((cam.fy - 240.0 / (30f64.to_radians().tan())).abs() < 1e-9);
        // Tools: cauter left (smaller u), grasper right.
        let c = tool_pose(&cam, [0.0; 3], 10.0, 10.0, 20.0, -1.0);
        let g = tool_pose(&cam, [0.0; 3], 10.0, 10.0, 20.0, 1.0);
        assert!(cam.project(c.position).unwrap()[0] < 320.0);
        assert!(cam.project(g.position).unwrap()[0] > 320.0);
        // A square drawn right, down, left, up on the screen is clockwise.
        assert!(screen_clockwise_area2(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]) > 0.0);
    }
}
