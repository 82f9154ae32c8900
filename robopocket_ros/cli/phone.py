"""``robopocket phone --replay EPISODE_DIR``: stream a recorded episode as its phone did."""

from __future__ import annotations

import argparse

from robopocket_ros.cli.errors import UsageError

HELP = 'play a phone: stream a recorded episode to a phone bridge over protocol v1'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``robopocket phone``."""
    parser.add_argument('--replay', required=True, metavar='EPISODE_DIR',
                        help='episode bag directory, e.g. DATA_ROOT/episodes/<id>')
    parser.add_argument('--url', default='ws://127.0.0.1:8765/v1',
                        help='bridge URL (default %(default)s)')
    parser.add_argument('--token', required=True, help="the bridge's pairing token")
    parser.add_argument('--device', default=None,
                        help='device name to connect as (default: the recorded device)')
    parser.add_argument('--source-device', default=None,
                        help='which recorded device to replay (rig episodes record two)')
    parser.add_argument('--speed', type=float, default=1.0,
                        help='playback speed factor (default 1: the recorded pace)')
    parser.add_argument('--no-record', action='store_true',
                        help='do not wrap the stream in an episode start/stop')
    parser.add_argument('--ack-timeout', type=float, default=10.0,
                        help='seconds to wait for the episode_ack of the stop (default 10)')


def run(args: argparse.Namespace) -> int:
    """Connect, stream, stop; print what the bridge answered. Returns 0 on success, 1 when
    the bridge reported errors. An episode that cannot be replayed is bad input
    (UsageError); a bridge that refuses the phone raises PhoneClientError (exit 1)."""
    import asyncio

    from robopocket_ros.dataset import DatasetError
    from robopocket_ros.phone import PhoneClient
    from robopocket_ros.phone.replay import load_replay, stream_replay

    if args.speed <= 0:
        raise UsageError('--speed must be positive')
    try:
        plan = load_replay(args.replay, args.source_device)
    except (DatasetError, OSError) as exc:
        raise UsageError(f'cannot replay {args.replay}: {exc}') from exc

    async def go() -> int:
        # one arm of a rig take replays as a phone of its own (a rig take needs both arms)
        phone = PhoneClient(args.url, args.token, args.device or plan.device, plan.camera,
                            plan.tcp_in_camera, rig=plan.meta.rig, arm='single',
                            user=plan.meta.user)
        await phone.connect()
        try:
            sent = await stream_replay(phone, plan, args.speed, record=not args.no_record)
            print(f'sent {sent} frames of episode {plan.meta.episode_id} as '
                  f'{phone.hello.device}')
            errors = phone.errors.qsize()
            if errors:
                print(f'the bridge reported {errors} errors, first: '
                      f'{phone.errors.get_nowait()}')
            if not args.no_record:
                try:
                    async with asyncio.timeout(args.ack_timeout):
                        while True:
                            ack = await phone.episode_ack.get()
                            print(f'episode_ack: {ack.action} → {ack.status} '
                                  f'({ack.frames} frames) {ack.reason}'.rstrip())
                            if ack.action != 'start':
                                break
                except TimeoutError:
                    print('no episode_ack for the stop (is the dataset_writer running?)')
            return 0 if errors == 0 else 1
        finally:
            await phone.close()

    return asyncio.run(go())
