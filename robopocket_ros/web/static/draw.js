// The 2-D preview: the camera image with the foresight (magenta) and the replay (cyan)
// projected on top with the pinhole intrinsics sent in hello.

import { projectPoint } from './pose.js';

export const FORESIGHT_COLOUR = '#ff00ff';
export const REPLAY_COLOUR = '#00ffff';
const WAYPOINT_RADIUS = 6;
const REPLAY_RADIUS = 3;
const LINE_WIDTH = 2;

/** Pixels of the positions of `poses` (ARKit world), null where behind the camera. */
export function projectPath(cam, cameraPose, poses) {
  return poses.map((p) => projectPoint(cam, cameraPose, p));
}

/** Draw a path: a line through consecutive visible points, then a dot on each. */
function drawPath(ctx, pixels, colour, radius) {
  ctx.strokeStyle = colour;
  ctx.fillStyle = colour;
  ctx.lineWidth = LINE_WIDTH;
  ctx.beginPath();
  let pen = false;
  for (const px of pixels) {
    if (px === null) { pen = false; continue; }
    if (pen) ctx.lineTo(px[0], px[1]); else ctx.moveTo(px[0], px[1]);
    pen = true;
  }
  ctx.stroke();
  for (const px of pixels) {
    if (px === null) continue;
    ctx.beginPath();
    ctx.arc(px[0], px[1], radius, 0, 2 * Math.PI);
    ctx.fill();
  }
}

/**
 * Redraw the preview: `image` (a canvas holding the last captured frame, or null), then the
 * replay and the foresight seen from `cameraPose`.
 */
export function drawPreview(canvas, { image, cam, cameraPose, foresight, replay }) {
  const ctx = canvas.getContext('2d');
  if (image) ctx.drawImage(image, 0, 0, canvas.width, canvas.height);
  else {
    ctx.fillStyle = '#202428';
    ctx.fillRect(0, 0, canvas.width, canvas.height);
  }
  if (replay) drawPath(ctx, projectPath(cam, cameraPose, replay.poses), REPLAY_COLOUR,
                       REPLAY_RADIUS);
  if (foresight) drawPath(ctx, projectPath(cam, cameraPose, foresight.poses),
                          FORESIGHT_COLOUR, WAYPOINT_RADIUS);
}
