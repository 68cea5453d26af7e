// The snakejax 3D view: draws the rollout held in <script id="snakejax-data"> (snakejax/viz/view.py)
// with three.js.  World axes are the simulation's: z up, lengths in cube sides.  The page renders on
// demand (a frame change, a camera move, a resize), so an idle page costs nothing.
(() => {
  'use strict';
  const D = JSON.parse(document.getElementById('snakejax-data').textContent);
  const bytes = (b64) => {
    const s = atob(b64);
    const u = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return u;
  };
  const f32 = (b64) => new Float32Array(bytes(b64).buffer);
  const i32 = (b64) => new Int32Array(bytes(b64).buffer);
  const $ = (id) => document.getElementById(id);
  const fmt = (x, d = 3) => (x === null || x === undefined || !isFinite(x) ? '—' : Number(x).toFixed(d));

  const F = D.frame_count;
  const time = f32(D.time);
  const side = D.side;

  THREE.Object3D.DEFAULT_UP.set(0, 0, 1);
  const canvas = $('view');
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xeef1f5);
  const camera = new THREE.PerspectiveCamera(40, 1, 0.05, 2000);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8170, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.8);
  sun.position.set(-4, -6, 10);
  scene.add(sun);

  // -- the ground: a height grid (a plane by its corners), with grid lines every length unit --
  const G = D.ground;
  const gz = f32(G.z);
  const gx = (i) => G.x0 + ((G.x1 - G.x0) * i) / (G.nx - 1);
  const gy = (j) => G.y0 + ((G.y1 - G.y0) * j) / (G.ny - 1);
  function groundHeight(x, y) { // bilinear in the grid (exact on a plane)
    const u = Math.min(Math.max(((x - G.x0) / (G.x1 - G.x0)) * (G.nx - 1), 0), G.nx - 1);
    const v = Math.min(Math.max(((y - G.y0) / (G.y1 - G.y0)) * (G.ny - 1), 0), G.ny - 1);
    const i = Math.min(Math.floor(u), G.nx - 2), j = Math.min(Math.floor(v), G.ny - 2);
    const a = u - i, b = v - j;
    const z = (ii, jj) => gz[jj * G.nx + ii];
    return (1 - a) * (1 - b) * z(i, j) + a * (1 - b) * z(i + 1, j) + (1 - a) * b * z(i, j + 1) + a * b * z(i + 1, j + 1);
  }
  {
    const pos = new Float32Array(G.nx * G.ny * 3);
    const col = new Float32Array(G.nx * G.ny * 3);
    let zmin = Infinity, zmax = -Infinity;
    for (let k = 0; k < gz.length; k++) { zmin = Math.min(zmin, gz[k]); zmax = Math.max(zmax, gz[k]); }
    const low = new THREE.Color(0xcdc6b4), high = new THREE.Color(0x9c8f70), c = new THREE.Color();
    for (let j = 0; j < G.ny; j++) {
      for (let i = 0; i < G.nx; i++) {
        const k = j * G.nx + i;
        pos.set([gx(i), gy(j), gz[k]], 3 * k);
        const t = G.kind === 'plane' || zmax - zmin < 1e-9 ? 0 : (gz[k] - zmin) / (zmax - zmin);
        c.copy(low).lerp(high, t);
        col.set([c.r, c.g, c.b], 3 * k);
      }
    }
    const index = [];
    for (let j = 0; j < G.ny - 1; j++) {
      for (let i = 0; i < G.nx - 1; i++) {
        const a = j * G.nx + i, b = a + 1, d = a + G.nx, e = d + 1;
        index.push(a, b, e, a, e, d);
      }
    }
    const geo = new THREE.BufferGeometry();
    geo.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    geo.setAttribute('color', new THREE.BufferAttribute(col, 3));
    geo.setIndex(index);
    geo.computeVertexNormals();
    const mat = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide,
      polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 });
    scene.add(new THREE.Mesh(geo, mat));
    const lines = [];
    const steps = G.kind === 'plane' ? 1 : Math.max(G.nx, G.ny);
    for (let x = Math.ceil(G.x0); x <= G.x1; x++) {
      for (let s = 0; s < steps; s++) {
        const y0 = G.y0 + ((G.y1 - G.y0) * s) / steps, y1 = G.y0 + ((G.y1 - G.y0) * (s + 1)) / steps;
        lines.push(x, y0, groundHeight(x, y0) + 1e-3, x, y1, groundHeight(x, y1) + 1e-3);
      }
    }
    for (let y = Math.ceil(G.y0); y <= G.y1; y++) {
      for (let s = 0; s < steps; s++) {
        const x0 = G.x0 + ((G.x1 - G.x0) * s) / steps, x1 = G.x0 + ((G.x1 - G.x0) * (s + 1)) / steps;
        lines.push(x0, y, groundHeight(x0, y) + 1e-3, x1, y, groundHeight(x1, y) + 1e-3);
      }
    }
    const lg = new THREE.BufferGeometry();
    lg.setAttribute('position', new THREE.Float32BufferAttribute(lines, 3));
    scene.add(new THREE.LineSegments(lg, new THREE.LineBasicMaterial({ color: 0x8d8877, transparent: true, opacity: 0.55 })));
  }

  // -- the worms --
  const groundColor = new THREE.Color(0xd0107a), selfColor = new THREE.Color(0x00a0a0);
  const zAxis = new THREE.Vector3(0, 0, 1);
  const tmp = { p: new THREE.Vector3(), d: new THREE.Vector3(), q: new THREE.Quaternion(), s: new THREE.Vector3(),
    m: new THREE.Matrix4() };
  const box = new THREE.BoxGeometry(side, side, side);
  const rod = new THREE.CylinderGeometry(0.025 * side, 0.025 * side, 1, 8).rotateX(Math.PI / 2).translate(0, 0, 0.5);
  const dot = new THREE.SphereGeometry(0.06 * side, 10, 6);
  const edges = new THREE.EdgesGeometry(box);
  const worms = D.worms.map((w) => {
    const ghost = w.role === 'copy';
    const group = new THREE.Group();
    group.position.set(w.offset[0], w.offset[1], w.offset[2]);
    scene.add(group);
    const base = new THREE.Color(w.color);
    const meshes = [];
    for (let s = 0; s < w.segments; s++) {
      const c = base.clone().offsetHSL(0, 0, s === 0 ? -0.18 : (s % 2 ? 0.08 : 0));
      const mat = ghost
        ? new THREE.MeshLambertMaterial({ color: c, transparent: true, opacity: 0.22, depthWrite: false })
        : new THREE.MeshLambertMaterial({ color: c });
      const m = new THREE.Mesh(box, mat);
      if (!ghost) m.add(new THREE.LineSegments(edges, new THREE.LineBasicMaterial({ color: 0x1d2330, transparent: true, opacity: 0.5 })));
      group.add(m);
      meshes.push(m);
    }
    const com = f32(w.com);
    const trailGeo = new THREE.BufferGeometry();
    trailGeo.setAttribute('position', new THREE.BufferAttribute(com, 3));
    const trail = new THREE.Line(trailGeo, new THREE.LineBasicMaterial({ color: ghost ? 0x6b7280 : 0x111827,
      transparent: true, opacity: ghost ? 0.35 : 0.9 }));
    group.add(trail);
    const out = { name: w.name, role: w.role, n: w.segments, pos: f32(w.pos), quat: f32(w.quat), com,
      phase: bytes(w.phase), cycle: i32(w.cycle), outcome: w.outcome, group, meshes, trail, ghost };
    if (w.contacts !== undefined) {
      out.rows = f32(w.contacts);
      out.start = i32(w.contact_start);
      let most = 1;
      for (let k = 0; k < F; k++) most = Math.max(most, out.start[k + 1] - out.start[k]);
      // One thin cylinder per force (length ∝ the normal force) and a dot at its point, drawn
      // through the body so that contacts under it stay visible.
      const mat = () => new THREE.MeshBasicMaterial({ color: 0xffffff, depthTest: false, transparent: true, opacity: 0.9 });
      out.arrows = new THREE.InstancedMesh(rod, mat(), most);
      out.points = new THREE.InstancedMesh(dot, mat(), most);
      for (const m of [out.arrows, out.points]) {
        m.renderOrder = 2;
        m.frustumCulled = false;
        for (let i = 0; i < most; i++) m.setColorAt(i, groundColor);
        m.count = 0;
      }
      group.add(out.arrows, out.points);
    }
    return out;
  });
  const main = worms[0];

  // The target heading, from the start along the ground.
  {
    const c0 = [main.com[0], main.com[1]];
    const dir = new THREE.Vector3(Math.cos(D.heading), Math.sin(D.heading), 0);
    const z = groundHeight(c0[0], c0[1]) + 0.02;
    const arrow = new THREE.ArrowHelper(dir, new THREE.Vector3(c0[0], c0[1], z), 0.4 * D.length, 0x0b7a3e, 0.5 * side, 0.3 * side);
    scene.add(arrow);
  }

  // -- camera and controls --
  const controls = new THREE.OrbitControls(camera, renderer.domElement);
  controls.target.set(main.com[0], main.com[1], main.com[2]);
  camera.position.set(main.com[0] + 0.3 * D.length, main.com[1] - 1.5 * D.length, main.com[2] + 0.65 * D.length);
  controls.update();
  controls.addEventListener('change', () => render());

  let cur = 0, renders = 0, following = null;
  const ui = { play: $('play'), slider: $('slider'), speed: $('speed'), follow: $('follow'), trail: $('trail'),
    contacts: $('contacts'), ghosts: $('ghosts') };
  ui.slider.max = String(F - 1);

  function render() {
    renderer.render(scene, camera);
    renders++;
  }

  function resize() {
    const w = canvas.clientWidth || window.innerWidth, h = canvas.clientHeight || window.innerHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
    render();
  }

  function comAt(w, k) { return [w.com[3 * k], w.com[3 * k + 1], w.com[3 * k + 2]]; }

  function phaseText(k) {
    const p = main.phase[k], c = main.cycle[k];
    if (p === 2) return `<span class="hold">holding the pause</span>: the ${D.n_cycles} scored cycles have ended`;
    const what = p === 1 ? '<span class="march">march</span>' : '<span class="pause">pause</span>';
    return `${what} · cycle ${Math.max(c, 1)} of ${D.n_cycles}`;
  }

  function scoreText(w) {
    const o = w.outcome;
    if (o.blew_up) return `${w.name}: blew up at t = ${fmt(o.time, 2)} s, not scored`;
    if (!o.completed) return `${w.name}: the ${D.n_cycles} cycles do not end within the ${fmt(time[F - 1], 2)} s shown (no score)`;
    return `${w.name}: score <b>${fmt(o.score, 4)}</b> length/s · ${fmt(o.distance, 3)} length in ${fmt(o.time, 2)} s` +
      (o.fell ? ' · fell (scored 0)' : '');
  }

  function setFrame(k) {
    k = Math.max(0, Math.min(F - 1, Math.round(Number(k) || 0)));
    cur = k;
    const showContacts = ui.contacts.checked, showTrail = ui.trail.checked, showGhosts = ui.ghosts.checked;
    for (const w of worms) {
      w.group.visible = !w.ghost || showGhosts;
      for (let s = 0; s < w.n; s++) {
        const i = k * w.n + s;
        w.meshes[s].position.set(w.pos[3 * i], w.pos[3 * i + 1], w.pos[3 * i + 2]);
        w.meshes[s].quaternion.set(w.quat[4 * i], w.quat[4 * i + 1], w.quat[4 * i + 2], w.quat[4 * i + 3]);
      }
      w.trail.visible = showTrail;
      w.trail.geometry.setDrawRange(0, k + 1);
      if (w.rows) {
        const a = w.start[k], b = w.start[k + 1], f = D.force_scale;
        for (let r = a; r < b; r++) {
          const o = 7 * r, j = r - a, col = w.rows[o + 6] > 0.5 ? selfColor : groundColor;
          tmp.p.set(w.rows[o], w.rows[o + 1], w.rows[o + 2]);
          tmp.d.set(w.rows[o + 3], w.rows[o + 4], w.rows[o + 5]);
          const len = Math.max(tmp.d.length() * f, 1e-6);
          tmp.q.setFromUnitVectors(zAxis, tmp.d.normalize());
          tmp.m.compose(tmp.p, tmp.q, tmp.s.set(1, 1, len));
          w.arrows.setMatrixAt(j, tmp.m);
          w.arrows.setColorAt(j, col);
          tmp.m.makeTranslation(tmp.p.x, tmp.p.y, tmp.p.z);
          w.points.setMatrixAt(j, tmp.m);
          w.points.setColorAt(j, col);
        }
        for (const m of [w.arrows, w.points]) {
          m.count = b - a;
          m.visible = showContacts;
          m.instanceMatrix.needsUpdate = true;
          if (m.instanceColor) m.instanceColor.needsUpdate = true;
        }
      }
    }
    if (ui.follow.checked) {
      const c = comAt(main, k);
      if (following) {
        const d = new THREE.Vector3(c[0] - following[0], c[1] - following[1], c[2] - following[2]);
        controls.target.add(d);
        camera.position.add(d);
        controls.update();
      }
      following = c;
    }
    ui.slider.value = String(k);
    $('frame').textContent = `frame ${k} / ${F - 1}`;
    const c = comAt(main, k);
    $('clock').textContent = `t = ${fmt(time[k], 2)} s · centre of mass (${fmt(c[0], 2)}, ${fmt(c[1], 2)}, ${fmt(c[2], 2)})`;
    $('phase').innerHTML = phaseText(k);
    render();
  }

  // -- playback --
  let playing = false, last = null, clock = 0;
  function tick(now) {
    if (!playing) return;
    if (last !== null) clock += ((now - last) / 1000) * Number(ui.speed.value);
    last = now;
    let k = Math.floor(clock / D.frame_dt + 1e-9);
    if (k >= F - 1) { k = F - 1; pause(); }
    if (k !== cur) setFrame(k);
    if (playing) requestAnimationFrame(tick);
  }
  function play() {
    if (F < 2) return;
    if (cur >= F - 1) setFrame(0);
    clock = cur * D.frame_dt;
    last = null;
    playing = true;
    ui.play.innerHTML = '&#10073;&#10073;';
    requestAnimationFrame(tick);
  }
  function pause() {
    playing = false;
    ui.play.innerHTML = '&#9654;';
  }

  ui.play.addEventListener('click', () => (playing ? pause() : play()));
  ui.slider.addEventListener('input', () => { pause(); setFrame(ui.slider.value); });
  ui.speed.addEventListener('change', () => { clock = cur * D.frame_dt; });
  ui.follow.addEventListener('change', () => {
    following = null;
    if (ui.follow.checked) {
      const c = comAt(main, cur);
      const d = new THREE.Vector3(c[0], c[1], c[2]).sub(controls.target);
      controls.target.add(d);
      camera.position.add(d);
      controls.update();
    }
    setFrame(cur);
  });
  for (const id of ['trail', 'contacts', 'ghosts']) ui[id].addEventListener('change', () => setFrame(cur));
  window.addEventListener('keydown', (e) => {
    if (e.target && e.target.tagName === 'SELECT') return;
    if (e.key === ' ') { e.preventDefault(); playing ? pause() : play(); }
    else if (e.key === 'ArrowRight') { pause(); setFrame(cur + 1); }
    else if (e.key === 'ArrowLeft') { pause(); setFrame(cur - 1); }
  });
  window.addEventListener('resize', resize);

  // -- text --
  $('title').textContent = D.title.replace(/ · snakejax$/, '') + ' — snakejax view';
  $('score').innerHTML = worms.filter((w) => !w.ghost).map(scoreText).join('<br>');
  $('scene').textContent = D.scene + (D.self_collision ? ' · solid body (segment–segment contact)' : '');
  const copies = worms.filter((w) => w.ghost).length;
  $('legend').innerHTML = [
    `<span><i style="background:${D.worms[0].color}"></i>${main.name}</span>`,
    copies ? `<span><i style="background:${D.worms[0].color};opacity:.3"></i>${copies} nudged cop${copies === 1 ? 'y' : 'ies'}</span>` : '',
    ...D.worms.filter((w) => w.role === 'compare').map((w) => `<span><i style="background:${w.color}"></i>${w.name}</span>`),
    '<span><i style="background:#111827;height:2px"></i>centre-of-mass trail</span>',
    '<span><i style="background:#d0107a"></i>ground normal force</span>',
    D.self_collision ? '<span><i style="background:#00a0a0"></i>segment–segment force</span>' : '',
    '<span><i style="background:#0b7a3e"></i>target heading</span>',
  ].join('');
  $('scene').title = `the same score: ${D.evaluate}`;

  window.snakejaxView = {
    frameCount: F,
    frameDt: D.frame_dt,
    get frameIndex() { return cur; },
    get time() { return time[cur]; },
    get com() { return comAt(main, cur); },
    get finalCom() { return comAt(main, F - 1); },
    get playing() { return playing; },
    get renders() { return renders; },
    score: main.outcome.score,
    outcome: main.outcome,
    worms: worms.map((w) => ({ name: w.name, role: w.role, segments: w.n, ghost: w.ghost })),
    setFrame,
    play,
    pause,
    // The pose drawn for worm w: each segment mesh's position and quaternion (x, y, z, w), as the
    // scene holds them (the compare worm's sideways offset is on its group, not here).
    pose(w = 0) {
      return worms[w].meshes.map((m) => ({ position: m.position.toArray(), quaternion: m.quaternion.toArray() }));
    },
    // Place the camera at ``position`` looking at ``target`` (world coordinates, [x, y, z]).
    setCamera(position, target) {
      controls.target.set(target[0], target[1], target[2]);
      camera.position.set(position[0], position[1], position[2]);
      controls.update();
      render();
    },
    contactCount(w = 0) { const v = worms[w]; return v.rows ? v.start[cur + 1] - v.start[cur] : 0; },
  };
  resize();
  setFrame(0);
  document.body.dataset.ready = '1';
})();
