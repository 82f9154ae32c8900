// Poses, the synthetic camera path and the pinhole projection (ARKit conventions).
//
// A pose is [x, y, z, qx, qy, qz, qw] in ARKit world (y up). The ARKit camera frame is
// x right, y up, z back (out of the screen), so a point in front of it has z < 0.

/** Hamilton product a ⊗ b of quaternions [x, y, z, w]. */
export function quatMultiply(a, b) {
  const [ax, ay, az, aw] = a;
  const [bx, by, bz, bw] = b;
  return [
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
    aw * bw - ax * bx - ay * by - az * bz,
  ];
}

/** The quaternion of a rotation by `angle` radians about a unit axis. */
export function quatAxisAngle(axis, angle) {
  const s = Math.sin(angle / 2);
  return [axis[0] * s, axis[1] * s, axis[2] * s, Math.cos(angle / 2)];
}

/** Rotate vector v by unit quaternion q. */
export function quatRotate(q, v) {
  const p = quatMultiply(quatMultiply(q, [v[0], v[1], v[2], 0]), [-q[0], -q[1], -q[2], q[3]]);
  return [p[0], p[1], p[2]];
}

/** Point p (world) in the frame of `pose`: R^T (p - t). */
export function toFrame(pose, p) {
  const q = [-pose[3], -pose[4], -pose[5], pose[6]];
  return quatRotate(q, [p[0] - pose[0], p[1] - pose[1], p[2] - pose[2]]);
}

/** The unit quaternion of a rotation matrix given by its columns (x, y, z axes). */
export function quatFromAxes(x, y, z) {
  const [m00, m10, m20] = x;
  const [m01, m11, m21] = y;
  const [m02, m12, m22] = z;
  const trace = m00 + m11 + m22;
  let q;
  if (trace > 0) {
    const s = 2 * Math.sqrt(trace + 1);
    q = [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, s / 4];
  } else if (m00 > m11 && m00 > m22) {
    const s = 2 * Math.sqrt(1 + m00 - m11 - m22);
    q = [s / 4, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s];
  } else if (m11 > m22) {
    const s = 2 * Math.sqrt(1 + m11 - m00 - m22);
    q = [(m01 + m10) / s, s / 4, (m12 + m21) / s, (m02 - m20) / s];
  } else {
    const s = 2 * Math.sqrt(1 + m22 - m00 - m11);
    q = [(m02 + m20) / s, (m12 + m21) / s, s / 4, (m10 - m01) / s];
  }
  const n = Math.hypot(...q);
  return q.map((c) => c / n);
}

/**
 * The synthetic camera path (?pose=synthetic), t in seconds since page start:
 * position x = 0.15 sin(2πt/8), y = 1.2 + 0.05 sin(2πt/5), z = -0.4 + 0.1 cos(2πt/8);
 * orientation q_yaw ⊗ q_pitch: yaw 0.3 sin(2πt/8) about +y, then pitch -0.5 about +x.
 */
export function syntheticPose(t) {
  const w8 = (2 * Math.PI * t) / 8;
  const w5 = (2 * Math.PI * t) / 5;
  const yaw = quatAxisAngle([0, 1, 0], 0.3 * Math.sin(w8));
  const pitch = quatAxisAngle([1, 0, 0], -0.5);
  const q = quatMultiply(yaw, pitch);
  return [0.15 * Math.sin(w8), 1.2 + 0.05 * Math.sin(w5), -0.4 + 0.1 * Math.cos(w8), ...q];
}

/**
 * Where "Place robot" puts the robot for the synthetic path: on a surface 0.4 m below the
 * path's centre, 0.3 m ahead of it, facing the camera; the whole path then stays valid for
 * the default robot (Rizon 4) and the default mount.
 */
export function syntheticRobotBase() {
  return [0, 0.8, -0.7, ...quatFromAxes([0, 0, 1], [1, 0, 0], [0, 1, 0])];
}

/**
 * The protocol pose of an XRRigidTransform. WebXR's local space is y up, -z forward like
 * ARKit world, and its viewer space is x right, y up, z back like the ARKit camera: the
 * mapping is the identity.
 */
export function poseFromXR(transform) {
  const p = transform.position;
  const o = transform.orientation;
  return [p.x, p.y, p.z, o.x, o.y, o.z, o.w];
}

/** Pinhole intrinsics of a w×h image from a WebXR view's projection matrix P. */
export function intrinsicsFromProjection(P, w, h) {
  return {
    fx: (P[0] * w) / 2,
    fy: (P[5] * h) / 2,
    cx: ((1 - P[8]) * w) / 2,
    cy: ((1 + P[9]) * h) / 2,
  };
}

/**
 * Pixel [u, v] of world point p seen by a camera at `cameraPose` with intrinsics `cam`
 * ({fx, fy, cx, cy}), or null when the point is not in front of the camera.
 */
export function projectPoint(cam, cameraPose, p) {
  const [x, y, z] = toFrame(cameraPose, p);
  if (z > -1e-3) return null;
  return [cam.cx + (cam.fx * x) / -z, cam.cy - (cam.fy * y) / -z];
}

/**
 * A robot base pose (REP 103: x forward, z up) at `point` on a horizontal surface, its x
 * axis pointing away from the camera (the camera's view direction, made horizontal).
 */
export function robotBaseAt(point, cameraPose) {
  const view = quatRotate(cameraPose.slice(3), [0, 0, -1]);
  let fx = view[0];
  let fz = view[2];
  const n = Math.hypot(fx, fz);
  if (n < 1e-6) { fx = 0; fz = -1; } else { fx /= n; fz /= n; }
  const z = [0, 1, 0];                  // robot up = ARKit up
  const x = [fx, 0, fz];                // robot forward
  const y = [fz, 0, -fx];               // z × x
  return [point[0], point[1], point[2], ...quatFromAxes(x, y, z)];
}

/**
 * Where the camera's view ray meets the horizontal plane `drop` metres below it (used to
 * place the robot without WebXR hit tests); 0.5 m ahead at that height when the ray does not
 * meet it within 3 m.
 */
export function pointAhead(cameraPose, drop = 0.4) {
  const d = quatRotate(cameraPose.slice(3), [0, 0, -1]);
  const s = d[1] < -1e-3 ? drop / -d[1] : Infinity;
  const reach = Math.hypot(d[0], d[2]) * s;
  if (reach <= 3) {
    return [cameraPose[0] + d[0] * s, cameraPose[1] - drop, cameraPose[2] + d[2] * s];
  }
  const h = Math.hypot(d[0], d[2]) || 1;
  return [cameraPose[0] + (0.5 * d[0]) / h, cameraPose[1] - drop,
          cameraPose[2] + (0.5 * d[2]) / h];
}
