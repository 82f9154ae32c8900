// The camera without WebXR raw camera access: getUserMedia video, captured into a canvas of
// the image size and encoded as JPEG.

export const JPEG_QUALITY = 0.8;

/** Start the back camera; resolves to a playing <video>, or null when there is none. */
export async function startCamera(width, height) {
  if (!navigator.mediaDevices?.getUserMedia) return null;
  try {
    const stream = await navigator.mediaDevices.getUserMedia({
      audio: false,
      video: { facingMode: 'environment', width: { ideal: width }, height: { ideal: height } },
    });
    const video = document.createElement('video');
    video.muted = true;
    video.playsInline = true;
    video.srcObject = stream;
    await video.play();
    return video;
  } catch (err) {
    console.warn('robopocket: no camera:', err);
    return null;
  }
}

/** Stop a camera started by startCamera. */
export function stopCamera(video) {
  video?.srcObject?.getTracks().forEach((track) => track.stop());
}

/**
 * Draw the current video frame into `canvas` (its size is the image size), cropped to the
 * canvas's aspect ratio; false when the video has no frame yet.
 */
export function captureVideo(video, canvas) {
  if (!video || video.readyState < 2 || !video.videoWidth) return false;
  const scale = Math.max(canvas.width / video.videoWidth, canvas.height / video.videoHeight);
  const sw = canvas.width / scale;
  const sh = canvas.height / scale;
  const sx = (video.videoWidth - sw) / 2;
  const sy = (video.videoHeight - sh) / 2;
  canvas.getContext('2d').drawImage(video, sx, sy, sw, sh, 0, 0, canvas.width, canvas.height);
  return true;
}

/** The canvas as JPEG bytes. */
export function encodeJpeg(canvas) {
  return new Promise((resolve, reject) => {
    canvas.toBlob((blob) => {
      if (!blob) { reject(new Error('JPEG encoding failed')); return; }
      blob.arrayBuffer().then((buffer) => resolve(new Uint8Array(buffer)), reject);
    }, 'image/jpeg', JPEG_QUALITY);
  });
}
