// The parameter form, generated from the server's own description of the parameters:
// the OGC process description (/processes/featdet-detect, its inputs' JSON schemas) when
// the server has one, else the JobParameters schema of /openapi.json. The preset comes
// first; every field shows the chosen preset's value; only the fields the user changed
// are sent (the preset fills the rest on the server, as for any client).

const FILE_LIKE = new Set(["file", "cloud", "input", "data"]);

/** [{name, title, description, schema}] from a process description, or null. */
function fromProcess(doc) {
  const inputs = doc && doc.inputs;
  if (!inputs || typeof inputs !== "object") return null;
  const list = Array.isArray(inputs)
    ? inputs.map((d) => [d.id, d])
    : Object.entries(inputs);
  const fields = [];
  for (const [name, d] of list) {
    const schema = d && d.schema;
    if (!name || !schema || FILE_LIKE.has(name) || isBinary(schema)) continue;
    fields.push({ name, title: d.title, description: d.description, schema });
  }
  return fields.length ? fields : null;
}

function isBinary(schema) {
  const s = JSON.stringify(schema);
  return /"format":"binary"|contentMediaType|contentEncoding|"type":"object"|"type":"array"/.test(s);
}

/** [{name, title, description, schema}] from the OpenAPI document's JobParameters. */
function fromOpenApi(doc) {
  const schemas = (doc.components && doc.components.schemas) || {};
  const params = schemas.JobParameters;
  if (!params || !params.properties) return null;
  const resolve = (s) => (s && s.$ref ? schemas[s.$ref.split("/").pop()] || {} : s);
  return Object.entries(params.properties).map(([name, s]) => {
    const schema = resolve(s);
    return { name, title: schema.title, description: schema.description, schema };
  });
}

/** The parameters' fields, from the best description the server offers.
 * The process description is looked up through the landing page's links (never by
 * guessing a URL: a 404 would be a console error in the browser). */
export async function loadParameterFields(root, fetchJson) {
  try {
    const landing = await fetchJson(`${root}/?f=json`);
    const link = (landing.links || []).find((l) => /\/processes$/.test(l.href || "") ||
      (l.rel || "").endsWith("/processes"));
    if (link) {
      const list = await fetchJson(link.href);
      const entry = (list.processes || []).find((p) => p.id === "featdet-detect");
      if (entry) {
        const self = (entry.links || []).find((l) => l.rel === "self" || l.rel === "process");
        const href = self ? self.href : `${link.href}/${entry.id}`;
        const fields = fromProcess(await fetchJson(href));
        if (fields) return { fields, source: "process description" };
      }
    }
  } catch (e) {
    // An unusable process description: the OpenAPI document describes the same model.
  }
  const doc = await fetchJson(`${root}/openapi.json`);
  const fields = fromOpenApi(doc);
  if (!fields) throw new Error("the OpenAPI document has no JobParameters schema");
  return { fields, source: "OpenAPI document" };
}

/** The schema's kind: {type, enum, nullable, min, max, exclusiveMin, exclusiveMax}. */
function describe(schema) {
  let s = schema;
  let nullable = false;
  const alts = s.anyOf || s.oneOf;
  if (alts) {
    const real = alts.filter((a) => a.type !== "null");
    nullable = real.length < alts.length;
    s = { ...real[0], ...Object.fromEntries(Object.entries(s).filter(([k]) => k !== "anyOf" && k !== "oneOf")) };
  }
  const type = Array.isArray(s.type) ? s.type.find((t) => t !== "null") : s.type;
  return {
    type: s.enum ? "enum" : type || "string",
    enum: s.enum,
    nullable,
    min: s.minimum, max: s.maximum,
    exclusiveMin: s.exclusiveMinimum, exclusiveMax: s.exclusiveMaximum,
  };
}

function rangeText(k) {
  if (k.type !== "number" && k.type !== "integer") return "";
  const lo = k.exclusiveMin !== undefined ? `(${k.exclusiveMin}` : k.min !== undefined ? `[${k.min}` : "(-inf";
  const hi = k.exclusiveMax !== undefined ? `${k.exclusiveMax})` : k.max !== undefined ? `${k.max}]` : "inf)";
  return `${k.type === "integer" ? "an integer" : "a number"} in ${lo}, ${hi}`;
}

/** The problem with `text` as a value of kind `k`, or "" if it is valid. */
function invalid(k, text) {
  if (k.type !== "number" && k.type !== "integer") return "";
  if (text.trim() === "") return "";
  const v = Number(text);
  if (!Number.isFinite(v)) return "not a number";
  if (k.type === "integer" && !Number.isInteger(v)) return "must be an integer";
  if (k.min !== undefined && v < k.min) return `must be at least ${k.min}`;
  if (k.max !== undefined && v > k.max) return `must be at most ${k.max}`;
  if (k.exclusiveMin !== undefined && v <= k.exclusiveMin) return `must be more than ${k.exclusiveMin}`;
  if (k.exclusiveMax !== undefined && v >= k.exclusiveMax) return `must be less than ${k.exclusiveMax}`;
  return "";
}

const FIRST = ["preset", "truth"];  // shown above the others, in this order

export class ParameterForm {
  /**
   * @param {HTMLFormElement} form
   * @param {Array} fields from loadParameterFields
   * @param {Object} presets name -> {parameter: value} (the server's presets), may be {}
   */
  constructor(form, fields, presets) {
    this.form = form;
    this.presets = presets || {};
    this.fields = [...fields].sort((a, b) => rank(a.name) - rank(b.name));
    this.inputs = new Map();  // name -> {el, kind, field}
    form.replaceChildren();
    const advanced = document.createElement("details");
    advanced.id = "advanced-params";
    const summary = document.createElement("summary");
    summary.textContent = "All parameters";
    advanced.appendChild(summary);
    for (const field of this.fields) {
      const row = this.row(field);
      (FIRST.includes(field.name) ? form : advanced).appendChild(row);
    }
    form.appendChild(advanced);
    this.applyPreset();
  }

  row(field) {
    const kind = describe(field.schema);
    const id = `param-${field.name}`;
    const row = document.createElement("div");
    row.className = "field";
    const label = document.createElement("label");
    label.htmlFor = id;
    label.textContent = field.name;
    label.title = field.description || "";
    let el;
    if (kind.type === "enum") {
      el = document.createElement("select");
      for (const v of kind.enum) {
        const o = document.createElement("option");
        o.value = String(v);
        o.textContent = String(v);
        el.appendChild(o);
      }
    } else if (kind.type === "boolean") {
      el = document.createElement("input");
      el.type = "checkbox";
    } else {
      el = document.createElement("input");
      if (kind.type === "number" || kind.type === "integer") {
        el.type = "number";
        el.step = kind.type === "integer" ? "1" : "any";
        if (kind.min !== undefined) el.min = String(kind.min);
        if (kind.max !== undefined) el.max = String(kind.max);
        el.inputMode = "decimal";
      } else {
        el.type = "text";
        if (field.name === "truth") {
          el.placeholder = "none (a vertex property, or color)";
          el.setAttribute("list", "truth-names");
          const list = document.createElement("datalist");
          list.id = "truth-names";
          for (const v of ["label", "color"]) {
            const o = document.createElement("option");
            o.value = v;
            list.appendChild(o);
          }
          row.appendChild(list);
        }
      }
    }
    el.id = id;
    el.name = field.name;
    el.title = field.description || "";
    const error = document.createElement("span");
    error.className = "field-error";
    error.setAttribute("aria-live", "polite");
    const hint = document.createElement("span");
    hint.className = "range";
    hint.textContent = [rangeText(kind), field.description].filter(Boolean).join(". ");
    row.append(label, el, hint, error);
    const entry = { el, kind, field, changed: false, error };
    this.inputs.set(field.name, entry);
    el.addEventListener(el.tagName === "SELECT" || el.type === "checkbox" ? "change" : "input", () => {
      entry.changed = true;
      el.classList.add("changed");
      this.check(entry);
      if (field.name === "preset") this.applyPreset();
    });
    return row;
  }

  check(entry) {
    const problem = entry.el.type === "number" ? invalid(entry.kind, entry.el.value) : "";
    entry.el.setCustomValidity(problem);
    entry.el.classList.toggle("invalid", !!problem);
    entry.error.textContent = problem ? `${entry.field.name} ${problem}` : "";
    return !problem;
  }

  /** The value the current preset gives `name` (the schema's default without presets). */
  presetValue(name) {
    const preset = this.value("preset") || "default";
    const values = this.presets[preset];
    if (values && name in values) return values[name];
    const entry = this.inputs.get(name);
    return entry ? entry.field.schema.default : undefined;
  }

  /** Show the chosen preset's values in every field the user has not changed. */
  applyPreset() {
    for (const [name, entry] of this.inputs) {
      if (entry.changed) continue;
      const v = name === "preset" ? entry.field.schema.default : this.presetValue(name);
      setValue(entry.el, v);
      entry.el.classList.remove("changed");
    }
  }

  reset() {
    for (const entry of this.inputs.values()) {
      entry.changed = false;
      entry.el.classList.remove("changed");
      entry.el.setCustomValidity("");
      entry.el.classList.remove("invalid");
      entry.error.textContent = "";
    }
    this.applyPreset();
  }

  value(name) {
    const entry = this.inputs.get(name);
    if (!entry) return undefined;
    const { el, kind } = entry;
    if (el.type === "checkbox") return el.checked;
    if (el.value.trim() === "") return null;
    if (kind.type === "number" || kind.type === "integer") return Number(el.value);
    if (kind.type === "enum") {
      const match = kind.enum.find((v) => String(v) === el.value);
      return match === undefined ? el.value : match;
    }
    return el.value.trim();
  }

  /** Set a field as if the user had typed it (e.g. truth=label for the sample). */
  set(name, v) {
    const entry = this.inputs.get(name);
    if (!entry) return;
    setValue(entry.el, v);
    entry.changed = true;
    entry.el.classList.add("changed");
    this.check(entry);
  }

  /** {params} to send, or throws with the first invalid field's problem. */
  params() {
    const out = {};
    let first = null;
    for (const [name, entry] of this.inputs) {
      if (!this.check(entry) && !first) first = entry;
      if (name !== "preset" && !entry.changed) continue;
      const v = this.value(name);
      if (v === null || v === undefined) continue;  // emptied: the preset's value
      out[name] = v;
    }
    if (first) {
      if (first.el.closest("details")) first.el.closest("details").open = true;
      first.el.focus();
      throw new Error(first.error.textContent);
    }
    return out;
  }
}

function rank(name) {
  const i = FIRST.indexOf(name);
  return i < 0 ? FIRST.length : i;
}

function setValue(el, v) {
  if (el.type === "checkbox") el.checked = !!v;
  else el.value = v === null || v === undefined ? "" : String(v);
}
