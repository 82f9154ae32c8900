// The handheld's gripper board over Web Bluetooth (documented in docs/web-phone.md).
//
// GATT service 4f9a0001-7c1e-4b9c-9d8f-52a1c0b0e001, characteristic
// 4f9a0002-7c1e-4b9c-9d8f-52a1c0b0e001 (notify): little-endian uint16, the gripper width in
// 0.1 mm units (0..65535 -> 0..6.5535 m), clipped here to 0..1 m.

export const GRIPPER_SERVICE = '4f9a0001-7c1e-4b9c-9d8f-52a1c0b0e001';
export const GRIPPER_WIDTH = '4f9a0002-7c1e-4b9c-9d8f-52a1c0b0e001';

/** Metres from one characteristic value (a DataView). */
export function widthFromValue(view) {
  return Math.min(1, view.getUint16(0, true) / 10000);
}

/** Whether this browser has Web Bluetooth. */
export const bluetoothAvailable = () => Boolean(navigator.bluetooth?.requestDevice);

/**
 * Ask the user for the gripper board and subscribe to its width; calls onWidth(metres) on
 * every notification and onDisconnect() when the board goes away.
 */
export async function connectGripper(onWidth, onDisconnect) {
  const device = await navigator.bluetooth.requestDevice({
    filters: [{ services: [GRIPPER_SERVICE] }],
  });
  device.addEventListener('gattserverdisconnected', onDisconnect);
  const server = await device.gatt.connect();
  const service = await server.getPrimaryService(GRIPPER_SERVICE);
  const characteristic = await service.getCharacteristic(GRIPPER_WIDTH);
  characteristic.addEventListener('characteristicvaluechanged',
                                  (event) => onWidth(widthFromValue(event.target.value)));
  await characteristic.startNotifications();
  return device.name || 'gripper';
}
