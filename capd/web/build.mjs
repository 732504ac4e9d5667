// Builds the monitor's page into capd/web/dist from src/ and the npm packages it imports:
// one bundle (esbuild), the page and its styles, and the licences of every bundled package.
// Run by `npm run build`, and by the wheel/editable build (hatch_build.py) when npm is there.
import { build } from 'esbuild';
import { copyFileSync, mkdirSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));
const root = join(here, '..', '..');
const out = join(here, 'dist');
rmSync(out, { recursive: true, force: true });
mkdirSync(out, { recursive: true });

const result = await build({
  entryPoints: [join(here, 'src', 'main.js')],
  bundle: true, format: 'esm', minify: true, sourcemap: false, target: 'es2020',
  outfile: join(out, 'monitor.js'), metafile: true, legalComments: 'none', logLevel: 'warning',
});
copyFileSync(join(here, 'src', 'index.html'), join(out, 'index.html'));
copyFileSync(join(here, 'src', 'monitor.css'), join(out, 'monitor.css'));

// Every npm package that ended up in the bundle, with its version and licence text.
const packages = new Set();
for (const input of Object.keys(result.metafile.inputs)) {
  const match = input.match(/node_modules\/((?:@[^/]+\/)?[^/]+)\//);
  if (match) packages.add(match[1]);
}
let notice = 'JavaScript bundled into capd\'s monitor page (capd/web/dist/monitor.js), from npm:\n';
for (const name of [...packages].sort()) {
  const folder = join(root, 'node_modules', name);
  const manifest = JSON.parse(readFileSync(join(folder, 'package.json'), 'utf8'));
  let text = '';
  for (const file of ['LICENSE', 'LICENSE.md', 'LICENSE.txt', 'license']) {
    try { text = readFileSync(join(folder, file), 'utf8'); break; } catch { /* the next name */ }
  }
  if (!text) throw new Error(`${name}: no licence file in its package`);
  notice += `\n== ${name} ${manifest.version} (${manifest.license}) ==\n\n${text}\n`;
}
writeFileSync(join(out, 'licenses.txt'), notice);
console.log(`monitor page built in ${out} (${[...packages].join(', ')})`);
