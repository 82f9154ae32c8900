// The camera model sent in hello and the handheld's calibration, kept in localStorage:
// `robopocket.calibration` {fx, fy, cx, cy, width, height} and `robopocket.tcp_in_camera`
// [x, y, z, qx, qy, qz, qw] (the TCP in the ARKit camera frame).

const CALIBRATION_KEY = 'robopocket.calibration';
const TCP_KEY = 'robopocket.tcp_in_camera';
// The simulated gripper's mount (sim/render.py CameraMount): the TCP 16 cm ahead of the
// camera along its view and 2 cm above its centre, the approach axis (TCP z) along the view,
// tilted 0.25 rad. (An identity rotation would point the approach axis back at the user.)
const DEFAULT_TCP_IN_CAMERA = [0, 0.021, -0.1602, 0.9922, 0, 0, 0.1247];
const INTRINSICS = ['fx', 'fy', 'cx', 'cy'];

function readStored(key) {
  try {
    return JSON.parse(window.localStorage.getItem(key) ?? 'null');
  } catch {
    return null;
  }
}

const validIntrinsics = (k) => Boolean(k) && INTRINSICS.every((name) => Number.isFinite(k[name]))
  && k.fx > 0 && k.fy > 0;

/**
 * The pinhole camera of width×height images without WebXR: the stored calibration (scaled
 * to this image size), else fx = fy = width and the principal point at the centre.
 */
export function cameraModel(width, height) {
  const cal = readStored(CALIBRATION_KEY);
  let k = { fx: width, fy: width, cx: width / 2, cy: height / 2 };
  if (validIntrinsics(cal)) {
    const sx = cal.width > 0 ? width / cal.width : 1;
    const sy = cal.height > 0 ? height / cal.height : 1;
    k = { fx: cal.fx * sx, fy: cal.fy * sy, cx: cal.cx * sx, cy: cal.cy * sy };
  }
  return { model: 'pinhole', width, height, ...k, distortion: [] };
}

/** Store a calibration {fx, fy, cx, cy, width, height}; false when it is not usable. */
export function storeCalibration(cal) {
  if (!validIntrinsics(cal)) return false;
  window.localStorage.setItem(CALIBRATION_KEY, JSON.stringify(cal));
  return true;
}

/** Forget the stored calibration (back to the default intrinsics). */
export function clearCalibration() {
  window.localStorage.removeItem(CALIBRATION_KEY);
}

/** The TCP pose in the ARKit camera frame: stored, else the default handheld's. */
export function tcpInCamera() {
  const stored = readStored(TCP_KEY);
  const ok = Array.isArray(stored) && stored.length === 7 && stored.every(Number.isFinite);
  return ok ? stored : DEFAULT_TCP_IN_CAMERA;
}

/** Whether two camera models give the same hello (within 1e-3 px). */
export const sameCamera = (a, b) => ['width', 'height', ...INTRINSICS]
  .every((name) => Math.abs(a[name] - b[name]) < 1e-3);
