// Binary PLY reader for the labelled clouds the service writes (results?format=ply):
// the vertex element's x/y/z, scalar_label, scalar_saliency and nx/ny/nz, straight into
// typed arrays (no per-point objects), so a million points load in well under a second.

const TYPES = {
  char: ["getInt8", 1], int8: ["getInt8", 1],
  uchar: ["getUint8", 1], uint8: ["getUint8", 1],
  short: ["getInt16", 2], int16: ["getInt16", 2],
  ushort: ["getUint16", 2], uint16: ["getUint16", 2],
  int: ["getInt32", 4], int32: ["getInt32", 4],
  uint: ["getUint32", 4], uint32: ["getUint32", 4],
  float: ["getFloat32", 4], float32: ["getFloat32", 4],
  double: ["getFloat64", 8], float64: ["getFloat64", 8],
};

/** Parse the header: {format, elements: [{name, count, props: [{name, type, list}]}], bodyStart}. */
export function parseHeader(buffer) {
  const bytes = new Uint8Array(buffer, 0, Math.min(buffer.byteLength, 1 << 16));
  const text = new TextDecoder("latin1").decode(bytes);
  const end = text.indexOf("end_header");
  if (!text.startsWith("ply") || end < 0) throw new Error("not a PLY file (no 'ply' magic or no end_header)");
  let bodyStart = end + "end_header".length;
  if (text[bodyStart] === "\r") bodyStart += 1;
  if (text[bodyStart] !== "\n") throw new Error("PLY header does not end with a newline");
  bodyStart += 1;
  const header = { format: null, elements: [], bodyStart };
  for (const raw of text.slice(0, end).split(/\r?\n/)) {
    const words = raw.trim().split(/\s+/);
    if (words[0] === "format") header.format = words[1];
    else if (words[0] === "element") header.elements.push({ name: words[1], count: Number(words[2]), props: [] });
    else if (words[0] === "property") {
      const el = header.elements[header.elements.length - 1];
      if (!el) throw new Error("PLY property before any element");
      if (words[1] === "list") el.props.push({ name: words[4], type: words[3], countType: words[2], list: true });
      else el.props.push({ name: words[2], type: words[1], list: false });
    }
  }
  return header;
}

/**
 * Read the vertices of a binary PLY.
 * Returns {count, positions: Float32Array(3n) centred on the bounding box, center: [x,y,z],
 * radius (half the box diagonal), extent: [dx,dy,dz], labels: Uint8Array(n) | null,
 * saliency: Float32Array(n) | null, normals: Int8Array(3n) (unit normals x127) | null}.
 */
export function readPly(buffer) {
  const header = parseHeader(buffer);
  if (header.format !== "binary_little_endian" && header.format !== "binary_big_endian") {
    throw new Error(`PLY format ${header.format} is not read by the viewer (binary only)`);
  }
  const little = header.format === "binary_little_endian";
  let offset = header.bodyStart;
  let vertex = null;
  for (const el of header.elements) {
    if (el.name === "vertex") { vertex = el; break; }
    // Elements before the vertices can be skipped only when their records have one size.
    if (el.props.some((p) => p.list)) throw new Error(`PLY element '${el.name}' before the vertices has lists`);
    offset += el.count * el.props.reduce((s, p) => s + TYPES[p.type][1], 0);
  }
  if (!vertex) throw new Error("PLY has no vertex element");
  if (vertex.props.some((p) => p.list)) throw new Error("PLY vertex element has list properties");
  let stride = 0;
  const at = {};
  for (const p of vertex.props) {
    const t = TYPES[p.type];
    if (!t) throw new Error(`PLY property type ${p.type} is unknown`);
    at[p.name] = { offset: stride, get: t[0] };
    stride += t[1];
  }
  for (const name of ["x", "y", "z"]) if (!at[name]) throw new Error(`PLY vertices have no '${name}'`);
  const n = vertex.count;
  if (offset + n * stride > buffer.byteLength) throw new Error("PLY file is shorter than its header declares");
  const view = new DataView(buffer);
  const reader = (prop) => {
    const { offset: o, get } = at[prop];
    const fn = view[get].bind(view);
    return (i) => fn(offset + i * stride + o, little);
  };
  const gx = reader("x"), gy = reader("y"), gz = reader("z");
  const xyz = new Float64Array(3 * n);
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < n; i++) {
    const x = gx(i), y = gy(i), z = gz(i);
    xyz[3 * i] = x; xyz[3 * i + 1] = y; xyz[3 * i + 2] = z;
    if (x < lo[0]) lo[0] = x; if (x > hi[0]) hi[0] = x;
    if (y < lo[1]) lo[1] = y; if (y > hi[1]) hi[1] = y;
    if (z < lo[2]) lo[2] = z; if (z > hi[2]) hi[2] = z;
  }
  // Centred in float64 before the float32 copy: far-from-origin scans keep their precision.
  const center = n ? [0, 1, 2].map((k) => (lo[k] + hi[k]) / 2) : [0, 0, 0];
  const extent = n ? [0, 1, 2].map((k) => hi[k] - lo[k]) : [0, 0, 0];
  const positions = new Float32Array(3 * n);
  for (let i = 0; i < 3 * n; i++) positions[i] = xyz[i] - center[i % 3];
  const radius = Math.hypot(...extent) / 2 || 1;

  let labels = null;
  if (at.scalar_label) {
    const g = reader("scalar_label");
    labels = new Uint8Array(n);
    for (let i = 0; i < n; i++) labels[i] = g(i);
  }
  let saliency = null;
  if (at.scalar_saliency) {
    const g = reader("scalar_saliency");
    saliency = new Float32Array(n);
    for (let i = 0; i < n; i++) saliency[i] = g(i);
  }
  let normals = null;
  if (at.nx && at.ny && at.nz) {
    const a = reader("nx"), b = reader("ny"), c = reader("nz");
    normals = new Int8Array(3 * n);
    for (let i = 0; i < n; i++) {
      const x = a(i), y = b(i), z = c(i);
      const len = Math.hypot(x, y, z) || 1;
      normals[3 * i] = Math.round((127 * x) / len);
      normals[3 * i + 1] = Math.round((127 * y) / len);
      normals[3 * i + 2] = Math.round((127 * z) / len);
    }
  }
  return { count: n, positions, center, extent, radius, labels, saliency, normals };
}
