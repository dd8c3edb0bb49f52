// Real glTF clients for the tests (run by tests/blender/test_clients.py from a folder
// holding node_modules with `three` and `gltf-validator`):
//
//   node gltf_clients.mjs validate FILE.glb          -> {"errors": n, "warnings": n, "messages": [...]}
//     (messages: the first 20 errors and warnings)
//   node gltf_clients.mjs skin FILE.glb TIME OUT.bin  -> {"vertices": n, "meshes": [...]}
//
// `skin` loads the file with three.js's GLTFLoader, plays its first animation at TIME
// seconds through an AnimationMixer and writes, for every vertex of every SkinnedMesh,
// its position as stored (the mesh's own, unskinned) and its skinned position in world
// space (SkinnedMesh.getVertexPosition, three's own CPU skinning), as float32 x y z rows:
// all stored rows, then all posed rows.
import { readFileSync, writeFileSync } from "node:fs";

const [mode, file, ...rest] = process.argv.slice(2);
const bytes = readFileSync(file);

if (mode === "validate") {
  const validator = await import("gltf-validator");
  const report = await validator.default.validateBytes(new Uint8Array(bytes));
  const messages = report.issues.messages.filter((m) => m.severity <= 1).slice(0, 20);  // errors, warnings
  console.log(JSON.stringify({ errors: report.issues.numErrors, warnings: report.issues.numWarnings, messages }));
} else if (mode === "skin") {
  const THREE = await import("three");
  const { GLTFLoader } = await import("three/addons/loaders/GLTFLoader.js");
  const [time, out] = [Number(rest[0]), rest[1]];
  const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
  const gltf = await new Promise((resolve, reject) => new GLTFLoader().parse(buffer, "", resolve, reject));
  const scene = gltf.scene;
  const skinned = [];
  scene.traverse((o) => { if (o.isSkinnedMesh) skinned.push(o); });
  const restRows = skinned.flatMap((m) => Array.from(m.geometry.attributes.position.array));
  const pose = () => {
    scene.updateMatrixWorld(true);
    const rows = [];
    const v = new THREE.Vector3();
    for (const mesh of skinned) {
      const n = mesh.geometry.attributes.position.count;
      for (let i = 0; i < n; i++) {
        mesh.getVertexPosition(i, v);
        v.applyMatrix4(mesh.matrixWorld);
        rows.push(v.x, v.y, v.z);
      }
    }
    return rows;
  };
  const mixer = new THREE.AnimationMixer(scene);
  if (gltf.animations.length) {
    mixer.clipAction(gltf.animations[0]).play();
    mixer.setTime(time);
  }
  const posedRows = pose();
  writeFileSync(out, Buffer.from(new Float32Array([...restRows, ...posedRows]).buffer));
  console.log(JSON.stringify({
    vertices: restRows.length / 3,
    meshes: skinned.map((m) => ({ name: m.name, vertices: m.geometry.attributes.position.count })),
    animations: gltf.animations.map((a) => a.name),
  }));
} else {
  console.error(`unknown mode ${mode}`);
  process.exit(2);
}
