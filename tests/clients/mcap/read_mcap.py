"""Read an MCAP file with the PyPI `mcap` reader, as a user's script would, for galfenol's tests.

Prints one JSON object: the per-topic message counts, whether the file was complete (a summary
read by the seeking reader) or read as a stream up to a torn end, and the trace messages as
[run_id, k, x_d_m, y_meas_m, u_v, error_m] rows.

Usage: python3 read_mcap.py FILE.mcap
"""
import json
import sys
from collections import Counter

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

FIELDS = ["run_id", "k", "x_d_m", "y_meas_m", "u_v", "error_m", "d_hat_n", "lateness_ns", "flags"]


def main(path):
    counts = Counter()
    trace = []
    complete = True
    summary_counts = None
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is None or summary.statistics is None:
                raise McapError("no summary")
            summary_counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    except (McapError, ValueError):
        complete = False
    torn = None
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, record_size_limit=1 << 30)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                counts[channel.topic] += 1
                if channel.topic == "/trace":
                    d = json.loads(message.data)
                    trace.append([d[k] for k in FIELDS] + [message.log_time])
                elif schema.encoding != "jsonschema" or channel.message_encoding != "json":
                    raise SystemExit(f"{channel.topic}: encoding {channel.message_encoding}/{schema.encoding}")
                else:
                    json.loads(message.data)
        except McapError as e:
            torn = f"{type(e).__name__}: {e}"
    json.dump({"complete": complete, "summary_counts": summary_counts, "counts": counts, "torn": torn, "fields": FIELDS + ["log_time"], "trace": trace}, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
