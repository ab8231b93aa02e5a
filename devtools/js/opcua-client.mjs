// An independent OPC UA client (node-opcua) against cranegw's server: it finds the crane by the OPC 40020
// browse names, reads the axes, subscribes to the trolley's position, enables and calls MoveTo, and waits
// for the crane to arrive. tests/test_opcua.py runs it; it prints one JSON object.
//   node opcua-client.mjs ENDPOINT USER PASSWORD TARGET_M PKI_DIR
import {
  AttributeIds, ClientMonitoredItem, ClientSubscription, DataType, MessageSecurityMode, OPCUACertificateManager,
  OPCUAClient, SecurityPolicy, TimestampsToReturn, UserTokenType, makeBrowsePath,
} from "node-opcua";

const [endpoint, userName, password, targetText, pkiDir] = process.argv.slice(2);
const target = Number(targetText);
const URIS = {
  di: "http://opcfoundation.org/UA/DI/", robotics: "http://opcfoundation.org/UA/Robotics/",
  cranes: "http://opcfoundation.org/UA/CranesHoists/",
};

const certificateManager = new OPCUACertificateManager({ rootFolder: pkiDir, automaticallyAcceptUnknownCertificate: true });
const client = OPCUAClient.create({
  applicationName: "cranegw-opcua-check", securityMode: MessageSecurityMode.SignAndEncrypt,
  securityPolicy: SecurityPolicy.Basic256Sha256, endpointMustExist: false, clientCertificateManager: certificateManager,
  connectionStrategy: { maxRetry: 2, initialDelay: 500 },
});

async function resolve(session, start, path) {
  const result = await session.translateBrowsePath(makeBrowsePath(start, path));
  if (!result.targets || result.targets.length === 0) throw new Error(`no node at ${path}: ${result.statusCode}`);
  return result.targets[0].targetId;
}

async function read(session, nodeId) {
  return (await session.read({ nodeId, attributeId: AttributeIds.Value })).value.value;
}

const out = {};
await client.connect(endpoint);
try {
  const session = await client.createSession({ type: UserTokenType.UserName, userName, password });
  const namespaces = await session.readNamespaceArray();
  const ns = Object.fromEntries(Object.entries(URIS).map(([key, uri]) => [key, namespaces.indexOf(uri)]));
  out.namespaces = ns;
  const deviceSet = await resolve(session, "ObjectsFolder", `/${ns.di}:DeviceSet`);
  const cranes = (await session.browse({ nodeId: deviceSet, referenceTypeId: "HasComponent", resultMask: 63 })).references;
  const crane = cranes[0].nodeId;
  const own = cranes[0].browseName.namespaceIndex;
  out.crane = cranes[0].browseName.name;
  const typeRef = (await session.browse({ nodeId: crane, referenceTypeId: "HasTypeDefinition", resultMask: 63 })).references[0];
  const typeName = (await session.read({ nodeId: typeRef.nodeId, attributeId: AttributeIds.BrowseName })).value.value;
  out.crane_type = `${namespaces[typeName.namespaceIndex]}${typeName.name}`;
  const axis = await resolve(session, crane, `/${ns.robotics}:MotionDevices/${own}:Trolley/${ns.robotics}:Axes/${own}:trolley`);
  const position = await resolve(session, axis, `/${ns.di}:ParameterSet/${ns.robotics}:ActualPosition`);
  const speed = await resolve(session, axis, `/${ns.di}:ParameterSet/${ns.robotics}:ActualSpeed`);
  const state = await resolve(session, crane, `/${own}:Gateway/${own}:State`);
  out.position_before_m = await read(session, position);
  out.speed_before_m_s = await read(session, speed);
  const subscription = ClientSubscription.create(session, {
    requestedPublishingInterval: 100, requestedLifetimeCount: 600, requestedMaxKeepAliveCount: 20,
    maxNotificationsPerPublish: 100, publishingEnabled: true, priority: 1,
  });
  const changes = [];
  const item = ClientMonitoredItem.create(subscription, { nodeId: position, attributeId: AttributeIds.Value },
    { samplingInterval: 100, discardOldest: true, queueSize: 10 }, TimestampsToReturn.Both);
  item.on("changed", (value) => changes.push(value.value.value));
  const call = async (objectId, name, inputArguments) => {
    const methodId = await resolve(session, objectId, `/${own}:${name}`);
    const result = await session.call({ objectId, methodId, inputArguments });
    return [result.statusCode.name, ...result.outputArguments.map((v) => v.value)];
  };
  out.enable = await call(crane, "Enable", []);
  const deadlineEnable = Date.now() + 20000;
  while ((await read(session, state)) !== "HOLDING" && Date.now() < deadlineEnable) await new Promise((r) => setTimeout(r, 100));
  out.move = await call(axis, "MoveTo", [{ dataType: DataType.Double, value: target }]);
  const deadline = Date.now() + 90000;
  let now;
  for (;;) {
    await new Promise((r) => setTimeout(r, 200));
    now = { position: await read(session, position), state: await read(session, state) };
    if ((now.state === "HOLDING" && Math.abs(now.position - target) < 0.005) || Date.now() > deadline) break;
  }
  out.position_after_m = now.position;
  out.state_after = now.state;
  out.subscribed_values = changes.length;
  out.subscribed_max_m = Math.max(...changes);
  await subscription.terminate();
  await session.close();
} finally {
  await client.disconnect();
}
// node-opcua writes its own lines to stdout too: the result is the one line that starts with RESULT
console.log(`RESULT ${JSON.stringify(out)}`);
