// The 24 muscles in action order (fixed forever: app/sim/anatomy.py MUSCLE_NAMES), grouped for pickers.

export const MUSCLE_NAMES = [
  "rat", "lat", "rmt", "lmt", "rpt", "lpt", "rsm", "lsm", "rdm", "ldm", "rmp", "lmp",
  "rsp", "lsp", "rip", "lip", "rad", "lad", "ram", "lam", "rpm", "lpm", "rgh", "lgh",
];

export const MUSCLE_GROUPS = {
  at: "anterior temporalis",
  mt: "middle temporalis",
  pt: "posterior temporalis",
  sm: "superficial masseter",
  dm: "deep masseter",
  mp: "medial pterygoid",
  sp: "superior lateral pterygoid",
  ip: "inferior lateral pterygoid",
  ad: "anterior digastric",
  am: "anterior mylohyoid",
  pm: "posterior mylohyoid",
  gh: "geniohyoid",
};

export function muscleLabel(name) {
  const side = { r: "right", l: "left" }[name[0]];
  return `${side} ${MUSCLE_GROUPS[name.slice(1)]} (${name})`;
}

/** [{group: "superficial masseter", muscles: ["rsm", "lsm"]}, …] in action order. */
export function groupedMuscles() {
  return Object.entries(MUSCLE_GROUPS).map(([key, group]) => ({ group, muscles: ["r" + key, "l" + key] }));
}
