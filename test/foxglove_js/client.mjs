// The Foxglove app's own protocol client and ROS 2 decoder against dsmfnnc-live (test/test_live.py runs it).
//
//   node test/foxglove_js/client.mjs ws://127.0.0.1:8765 SUBPROTOCOL SECONDS TOPIC...
//
// @foxglove/ws-protocol's FoxgloveClient parses the server's frames; @foxglove/rosmsg parses each channel's
// advertised ros2msg definition and @foxglove/rosmsg2-serialization decodes its CDR messages (the libraries the app
// is built on); JSON channels are parsed as JSON.  Subscribes to TOPIC..., reads every parameter, sets one valid
// and one invalid value of /dsmfnnc_controller.force_limit_n, and after SECONDS prints one JSON line per event on
// stdout: {"serverInfo"}, {"advertised"}, {"message"} (topic, logTime ns, receipt ns, the decoded message),
// {"parameters"}, {"status"}.  A schema that does not parse, or a message that does not decode, is an "error" line.
// (CommonJS packages: their default export holds the names)
import wsProtocol from "@foxglove/ws-protocol";
import rosmsg from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const parseDefinition = rosmsg.parse;
const { MessageReader } = rosmsg2;

const [url, subprotocol, secondsArg, ...topics] = process.argv.slice(2);
const seconds = Number(secondsArg);
// the SDK's server speaks foxglove.sdk.v1 (SUBPROTOCOL; ws-protocol 0.8's client offers foxglove.websocket.v1 only):
// the message format is the same, so the library's client is given a socket opened with the SDK's subprotocol
const ws = new WebSocket(url, [subprotocol]);
const client = new FoxgloveClient({ ws });
// (the decoder gives float64[] as Float64Array, uint64 as BigInt: plain arrays and decimal strings in JSON)
const plain = (_k, v) => (typeof v === "bigint" ? v.toString() : ArrayBuffer.isView(v) ? Array.from(v) : v);
const out = (obj) => process.stdout.write(JSON.stringify(obj, plain) + "\n");
const channels = new Map();   // channel id -> {topic, decode}
const subscriptions = new Map();   // subscription id -> channel id

function decoderOf(channel) {
  if (channel.encoding === "json") {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  if (channel.encoding === "cdr" && channel.schemaEncoding === "ros2msg") {
    const reader = new MessageReader(parseDefinition(channel.schema, { ros2: true }));
    return (data) => reader.readMessage(data);
  }
  throw new Error(`no decoder for ${channel.encoding} / ${channel.schemaEncoding}`);
}

client.on("serverInfo", (info) => out({ serverInfo: info }));
client.on("status", (status) => out({ status }));
client.on("error", (err) => out({ error: `socket: ${err.message ?? err}` }));
client.on("advertise", (advertised) => {
  for (const ch of advertised) {
    try {
      channels.set(ch.id, { topic: ch.topic, decode: decoderOf(ch) });
      out({ advertised: { topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName } });
    } catch (err) {
      out({ error: `schema of ${ch.topic} (${ch.schemaName}): ${err.message}` });
      continue;
    }
    if (topics.includes(ch.topic)) {
      subscriptions.set(client.subscribe(ch.id), ch.id);
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const receipt = process.hrtime.bigint();
  const ch = channels.get(subscriptions.get(subscriptionId));
  if (ch === undefined) {
    out({ error: `a message on subscription ${subscriptionId}, which this client never made` });
    return;
  }
  try {
    out({ message: { topic: ch.topic, logTime: timestamp, receiptMonotonic: receipt, data: ch.decode(data) } });
  } catch (err) {
    out({ error: `message on ${ch.topic}: ${err.message}` });
  }
});
client.on("parameterValues", (values) => out({ parameters: values }));
client.on("open", () => {
  client.getParameters([], "all");
  setTimeout(() => {
    client.setParameters([{ name: "/dsmfnnc_controller.force_limit_n", value: 9.5 }], "valid");
    client.setParameters([{ name: "/dsmfnnc_controller.force_limit_n", value: -3.0 }], "invalid");
  }, 1000);
});
setTimeout(() => {
  client.close();
  process.exit(0);
}, seconds * 1000);
