// A Foxglove WebSocket client for galfenol's tests: connects to `galfenol foxglove`, checks what
// it advertises, subscribes to every channel, and prints what it decoded as JSON lines on stdout:
//   {"event":"advertise","topics":[...]} once,
//   {"topic":"/trace","log_time":"<ns>","data":{...}} per trace message until N of them,
//   {"topic":"/status"|"/rt"|"/latency","data":{...}} per other message,
//   {"event":"parameters",...} for the parameter round trip (with --set KEY=JSONVALUE),
// then exits 0. Anything unexpected, or no N trace messages within the timeout: exit 1.
//
// Usage: node client.js ws://127.0.0.1:PORT N [--timeout-s S] [--set KEY=JSONVALUE]
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, nArg, ...rest] = process.argv.slice(2);
const wanted = Number(nArg);
let timeoutS = 30, setArg = null;
for (let i = 0; i < rest.length; i++) {
  if (rest[i] === "--timeout-s") timeoutS = Number(rest[++i]);
  else if (rest[i] === "--set") setArg = rest[++i];
  else { console.error(`unknown argument ${rest[i]}`); process.exit(2); }
}
const out = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");
const fail = (why) => { process.stderr.write(`foxglove client: ${why}\n`, () => process.exit(1)); };
const timer = setTimeout(() => fail(`timeout after ${timeoutS} s (${got} trace messages of ${wanted})`), timeoutS * 1000);

// The foxglove SDK's servers speak the "foxglove.sdk.v1" subprotocol.
const client = new FoxgloveClient({ ws: new WebSocket(url, ["foxglove.sdk.v1"]) });
const decoder = new TextDecoder();
const topics = new Map();
let got = 0, done = false, capabilities = [];
const statuses = [];

client.on("serverInfo", (info) => { capabilities = info.capabilities; out({ event: "serverInfo", name: info.name, capabilities }); });
client.on("status", (s) => { statuses.push(s); out({ event: "status", level: s.level, message: s.message }); });
client.on("error", (e) => fail(`error: ${e}`));
client.on("close", () => { if (!done) fail("connection closed early"); });
client.on("advertise", (channels) => {
  out({ event: "advertise", topics: channels.map((c) => ({ topic: c.topic, encoding: c.encoding, schemaName: c.schemaName, schemaEncoding: c.schemaEncoding, schemaBytes: c.schema.length })) });
  for (const c of channels) topics.set(client.subscribe(c.id), c.topic);
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  if (done) return;
  const topic = topics.get(subscriptionId);
  const value = JSON.parse(decoder.decode(data));
  if (topic === "/trace") {
    if (got >= wanted) return;
    out({ topic, log_time: timestamp.toString(), data: value });
    if (++got === wanted) finishTrace();
  } else {
    out({ topic, data: value });
  }
});

// Exit once stdout has taken every line: writes to a pipe are asynchronous in Node, and
// process.exit would drop what is still queued.
function finish() { done = true; clearTimeout(timer); client.close(); process.stdout.write("", () => process.exit(0)); }

function finishTrace() {
  if (!setArg) return finish();
  if (!capabilities.includes("parameters")) fail("the server does not advertise the parameters capability");
  client.getParameters([], "get-all");
}

let before = null;
client.on("parameterValues", ({ id, parameters }) => {
  if (id === "get-all") {
    before = parameters;
    out({ event: "parameters", id, count: parameters.length, parameters });
    const [key, json] = [setArg.slice(0, setArg.indexOf("=")), setArg.slice(setArg.indexOf("=") + 1)];
    const value = JSON.parse(json);
    const param = typeof value === "number" ? { name: key, value, type: "float64" } : { name: key, value };
    statuses.length = 0;
    client.setParameters([param], "set");
  } else if (id === "set") {
    // Give a refusal's error status a moment to arrive (it is sent before the reply).
    setTimeout(() => {
      out({ event: "parameters", id, parameters, statuses: statuses.map((s) => ({ level: s.level, message: s.message })) });
      finish();
    }, 200);
  }
});
